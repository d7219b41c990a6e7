"""GPS L1 C/A acquisition: FFT parallel code-phase search (:mod:`.search`), detection
statistics (:mod:`.detection`) and the required-signal-duration Monte Carlo (:mod:`.montecarlo`).
Pure numpy/scipy."""
