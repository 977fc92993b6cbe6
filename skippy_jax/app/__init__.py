"""The application layer: CLI parsing, runs, outputs, plots and the benchmark harness. No
physics is computed here."""
