"""The runtime: pickd's state machine (`supervisor`), the planning worker process, the MCAP
records of each run. It talks to the real-time process only through daemon.rt's non-blocking
hand-offs; imports nothing of service or cli."""
