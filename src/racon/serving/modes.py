"""How a controller moves its characters; named here, apart from the controller, so that
clients and the gateway can read frames without importing the simulation and torch."""

KINEMATIC = "kinematic"  # no policy: the retrieved reference is played back
PHYSICS = "physics"  # a trained policy drives the simulated character
