"""Emitters: toolpath IR -> program text, one module per dialect."""
