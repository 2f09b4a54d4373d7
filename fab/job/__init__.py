"""The job layer: prepare a checked program; run, stop and resume a print session."""
