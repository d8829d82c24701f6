"""dmadrive: driver, simulated bench and experiments for a Dual Motor Actuator collision bench."""

__version__ = "0.1.0"
