"""bladevib_ros: vision-based vibration measurement of wind-turbine blades from a UAV."""
import os

# Every matrix product here is small (patches, 33 scales, modal windows), and each node shares the
# companion computer's few cores with the others: OpenBLAS' thread pool made the tracker ~4x and one
# modal window 4-10x slower on 2 cores (docs/bench/modal.md). It must be set before numpy loads
# OpenBLAS, so here, where every entry point (bladevib, the nodes, the benches) starts; a value the
# user set wins.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

__version__ = "0.1.0"
