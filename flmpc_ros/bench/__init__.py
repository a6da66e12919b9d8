"""flmpc-bench: controller speed and quality in process, the nodes over DDS, the soak."""

import os

# One BLAS thread, set before numpy loads its OpenBLAS (and scipy and CasADi theirs): every
# controller steps in a single thread, and a threaded OpenBLAS call (scipy's expm in AMPC's
# step) waits for its worker to get a core, which on a loaded machine inflates that row
# alone (docs/performance.md, "How the bench guards its figures"). A value given wins.
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
