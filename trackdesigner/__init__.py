"""trackdesigner: drone-racing track design, minimum-snap planning and flat-model control."""

__version__ = "0.1.0"
