"""Virtual firmwares (Marlin-like, A3200-like, Ultimus-like) served on pseudo-terminals."""
