"""Process exit codes shared by every ``uavfuse`` command (also in the README)."""

OK = 0               # finished or stopped by SIGINT/SIGTERM
FAILURE = 1          # an unexpected error (see the last log line)
BAD_CONFIG = 2       # the site/scenario file or the command line is invalid
BUS_UNAVAILABLE = 3  # the Zenoh router could not be reached / TLS refused
INPUT_UNAVAILABLE = 4  # a sensor source (video file, camera, replay folder) could not be opened
CHECK_FAILED = 5     # a pre-flight or evaluation check did not pass
INTERRUPTED = 130    # a run (sim run, the demo) stopped by SIGINT/SIGTERM before its end: partial results
MODEL_MISSING = 6    # a named or expected model file is missing or cannot be loaded (no restart helps)
