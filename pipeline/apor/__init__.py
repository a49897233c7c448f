from apor.loader import load  # noqa: F401  (apor.load; pandas is imported on first call)
