"""The application: the command line, scenario files and the built-in examples, reports, figures, sweeps."""
