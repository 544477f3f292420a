"""Front door on top of the library: command line, demo, evaluation protocols (and their parallel
engines), and the environment report.  Nothing in the library imports this package."""
