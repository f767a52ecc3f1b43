"""Reading the machine's CPU time by kind, which the benchmarks report beside their figures."""

from racon.runtime.cpu_times import FIELDS, cpu_shares, cpu_times


def test_this_machine_reports_every_kind_and_the_counts_only_grow():
    first = cpu_times()
    assert first is not None and set(first) == set(FIELDS)
    sum(i * i for i in range(200_000))  # some CPU time passes
    second = cpu_times()
    assert all(second[k] >= first[k] for k in FIELDS)


def test_shares_are_each_kinds_part_of_the_time_between_two_readings():
    before = dict.fromkeys(FIELDS, 100)
    after = {**before, "user": 160, "idle": 120, "steal": 120}
    shares = cpu_shares(before, after)
    assert shares["user"] == 0.6 and shares["idle"] == 0.2 and shares["steal"] == 0.2
    assert shares["system"] == 0.0 and sum(shares.values()) == 1.0
    assert cpu_shares(before, before) is None  # no time passed
    assert cpu_shares(None, after) is None


def test_a_file_that_is_not_proc_stat_gives_none(tmp_path):
    assert cpu_times(tmp_path / "missing") is None
    odd = tmp_path / "stat"
    odd.write_text("intr 1 2 3\n")
    assert cpu_times(odd) is None
    odd.write_text("cpu  1 2 3 4 5 6 7 8 0 0\ncpu0 1 2 3 4 5 6 7 8 0 0\n")
    assert cpu_times(odd) == dict(zip(FIELDS, range(1, 9), strict=True))


def test_the_machine_speed_probe_gives_a_rate():
    from racon.serving.bench import machine_speed

    speed = machine_speed(characters=8, control_steps=2)
    assert 100 < speed < 1e7  # control steps per second: a rate, not a time or a NaN
