import os

# Tests run the vision on one thread so that results never depend on scheduling.
os.environ.setdefault("OMP_NUM_THREADS", "1")
