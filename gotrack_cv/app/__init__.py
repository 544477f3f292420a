"""Front door: command line, demo, evaluation (and its parallel engines), metrics, drawing, file
I/O, and the environment report."""
