"""Camera agent: frame sources, detector, DeepSORT tracker, publisher (issue 4)."""
