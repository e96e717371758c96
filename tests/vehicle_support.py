"""The project's vehicle description, loaded once for the tests (design §11)."""

from runtime.config import load_vehicle

VEHICLE = load_vehicle()
