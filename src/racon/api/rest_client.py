"""A small client of the retriever's REST API on the standard library (urllib).

Used by ``racon retriever register``, the tests and the benchmark; anything else can use
curl (see docs/retriever.md).
"""

from __future__ import annotations

import json
import uuid
import zipfile
from dataclasses import dataclass
from io import BytesIO
from pathlib import Path
from urllib import error, request


@dataclass
class Reply:
    status: int
    body: dict
    content_type: str


def multipart(fields: dict[str, str], files: list[tuple[str, bytes]]) -> tuple[bytes, str]:
    """A multipart/form-data body (fields, then each file as part 'files')."""
    boundary = uuid.uuid4().hex
    out = BytesIO()
    for key, value in fields.items():
        out.write(
            f'--{boundary}\r\nContent-Disposition: form-data; name="{key}"\r\n\r\n'
            f"{value}\r\n".encode()
        )
    for name, data in files:
        quoted = name.replace("\\", "\\\\").replace('"', '\\"')
        out.write(
            f'--{boundary}\r\nContent-Disposition: form-data; name="files"; '
            f'filename="{quoted}"\r\nContent-Type: application/octet-stream\r\n\r\n'.encode()
        )
        out.write(data)
        out.write(b"\r\n")
    out.write(f"--{boundary}--\r\n".encode())
    return out.getvalue(), f"multipart/form-data; boundary={boundary}"


def zip_database(folder: str | Path) -> bytes:
    """A database folder (``racon db build`` output) zipped with the folder at the top."""
    folder = Path(folder)
    buf = BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_STORED) as z:
        for name in ("manifest.json", "arrays.npz"):
            z.write(folder / name, f"{folder.name}/{name}")
    return buf.getvalue()


class RestClient:
    def __init__(self, base_url: str, token: str | None = None, timeout_s: float = 300.0):
        self.base_url = base_url.rstrip("/")
        self.token = token
        self.timeout_s = timeout_s

    def _send(self, method: str, path: str, body: bytes | None = None, ctype: str | None = None):
        req = request.Request(self.base_url + path, data=body, method=method)
        if ctype:
            req.add_header("Content-Type", ctype)
        if self.token:
            req.add_header("Authorization", f"Bearer {self.token}")
        try:
            with request.urlopen(req, timeout=self.timeout_s) as resp:
                return Reply(resp.status, json.loads(resp.read() or b"{}"), resp.headers.get(
                    "content-type", ""
                ))  # fmt: skip
        except error.HTTPError as exc:
            raw = exc.read()
            try:
                body = json.loads(raw)
            except ValueError:
                body = {"detail": raw.decode(errors="replace")}
            return Reply(exc.code, body, exc.headers.get("content-type", ""))

    def register(
        self, name: str, files: list[tuple[str, bytes]], **options: str | int | bool
    ) -> Reply:
        fields = {"name": name}
        for key, value in options.items():
            if value is not None:
                fields[key] = str(value).lower() if isinstance(value, bool) else str(value)
        body, ctype = multipart(fields, files)
        return self._send("POST", "/databases", body, ctype)

    def list(self) -> Reply:
        return self._send("GET", "/databases")

    def get(self, name: str) -> Reply:
        return self._send("GET", f"/databases/{name}")

    def delete(self, name: str) -> Reply:
        return self._send("DELETE", f"/databases/{name}")
