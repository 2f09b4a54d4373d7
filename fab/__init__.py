"""voxfab fabrication: voxel stacks, toolpaths, checks, timing, emitters, printers and the CLI."""

__version__ = "0.1.0"
