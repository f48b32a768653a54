"""Visual localization: find a robot's camera position from one photo against a reference map."""

import os

# Two OpenMP runtimes share the cores in one process: numba's (SURF) and the one FAISS ships.
# By default an OpenMP worker spins a while after its parallel region ends, so the other
# runtime's next region (FAISS right after SURF) waits for cores held by spinning threads:
# a two-stage map's first-stage search took 1-12 ms after SURF against 0.8 ms with idle
# workers asleep (PASSIVE); a whole answer 2-6 % less (docs/design-figures.md, "Threads").
# Set before either runtime starts; an OMP_WAIT_POLICY of one's own is kept.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

__version__ = "0.1.0"
