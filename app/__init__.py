"""Visual localization: find a robot's camera position from one photo against a reference map."""

import os

# Two OpenMP runtimes share the cores in one process: numba's (SURF) and the one FAISS ships.
# By default an OpenMP worker spins a while after its parallel region ends, so the other
# runtime's next region (FAISS right after SURF) waits for cores held by spinning threads:
# a two-stage map's first-stage search took 1-12 ms after SURF against 0.8 ms with idle
# workers asleep (PASSIVE); a whole answer 2-6 % less (docs/design-figures.md, "Threads").
# Set before either runtime starts; an OMP_WAIT_POLICY of one's own is kept.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
# numpy's OpenBLAS (its own threads, not OpenMP) likewise: its workers spin ~0.1 s (2^28
# cycles) after every product before they sleep, on the cores the next stage needs. In a
# process that runs answers without the server's one-thread BLAS (the in-process benches and
# evaluations, a build's main process), a 5,000-reference map's exact k-NN right after an
# answer took 42.7 ms against 31.4 with them asleep at once (2^4 cycles, OpenBLAS's least),
# a loop of `near` answers 0.78x the CPU and 0.90x the wall time (docs/design-figures.md).
os.environ.setdefault("OPENBLAS_THREAD_TIMEOUT", "4")

__version__ = "0.1.0"
