"""The detector's class list (card order): the wire classes the camera can tell apart."""

DETECTOR_CLASSES: tuple[str, ...] = ("helicopter", "quadrotor", "bird", "airplane")
