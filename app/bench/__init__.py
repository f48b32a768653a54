"""The benchmarks of ``python -m app bench``: each prints figures (ratios against a baseline
measured in the same run where it can), beside the code it measures, none inside it.
``harness`` is what they share (the map, a real server on loopback, frames, timers)."""
