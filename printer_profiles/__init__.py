"""Shipped printer profiles (YAML), installed with voxfab so `--profile NAME` works from any install."""
