"""The sim process (``python -m server.sim.host``): the runner that steps the loop against the
wall clock, the live run's timeline and record, and the certificate monitor it feeds."""
