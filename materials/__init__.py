"""Shipped material (ink) files (YAML), installed with voxfab so `--material NAME` works from any install."""
