"""Suite-wide settings.  Single-threaded OpenBLAS, as the CLI sets it: the GP baseline's small solves run
7x slower with a thread pool on two cores (scipy#22438), and the suite shares the machine."""

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
