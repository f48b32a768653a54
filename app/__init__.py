"""Visual localization: find a robot's camera position from one photo against a reference map."""

__version__ = "0.1.0"
