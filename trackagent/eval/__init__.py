"""The eval layer: many jobs. Evaluations (trackers x scenes), reinit sweeps, the runtime
benchmark, the job store and its executors (serial, processes, Ray)."""
