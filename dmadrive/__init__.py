"""dmadrive: driver, simulated bench and experiments for a Dual Motor Actuator collision bench."""

__version__ = "0.1.0"


def __getattr__(name: str) -> object:
    # ``dmadrive.load_run`` without importing numpy and mcap on every ``import dmadrive``.
    if name == "load_run":
        from .record import load_run

        return load_run
    raise AttributeError(f"module 'dmadrive' has no attribute {name!r}")
