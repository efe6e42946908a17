"""Time, threads, I/O: the app, the control loop, the stage backends."""
