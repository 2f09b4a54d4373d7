"""Size limits on every input, checked before anything is allocated or read (docs/limits.md).

Each is far beyond any real beam or file, so it only ever stops a typo (``--voxels 1000000``) or a
hostile file (``/dev/zero`` as a curve) with one clear line instead of a MemoryError after a minute.
"""

from __future__ import annotations

MAX_VOXELS = 2000  # per beam: the compiler's own cap (fab.compiler.MAX_VOXELS_PER_BEAM); paper: <= 50
MAX_LAYERS = 1000  # per voxel: the profile's max_layers bound (a 0.3 mm layer: a 300 mm thick beam)
# The EA's memetic step holds every one-voxel neighbour of a design as a list of its genes, about
# 6 n m^2 genes for m voxels and n layers: 0.4 GB measured at 2000 x 3; so a search asks m^2 n <= this.
MAX_SEARCH_SIZE = MAX_VOXELS**2 * 3
MAX_NODES = 2001  # rod-model nodes (default 101 is already converged to ~1e-4; see docs/rod-model.md)
MAX_POPULATION = 5000  # EA population mu (default 80)
MAX_GENERATIONS = 100_000  # EA generations (default 60)
MAX_CURVE_POINTS = 10_000  # a user target curve (it is resampled to 401 points)

MiB = 1024 * 1024
MAX_DESIGN_FILE_BYTES = 1 * MiB  # a design file is ~2 KB; a 2000-voxel one with a 10,000-point curve ~0.5 MB
MAX_CURVE_FILE_BYTES = 1 * MiB  # 10,000 points of CSV are ~0.4 MB
MAX_PROFILE_FILE_BYTES = 256 * 1024  # a printer profile is ~3 KB
MAX_FIELD_PROGRAM_BYTES = 1 * MiB  # a field program is a few keyframes
MAX_MATERIAL_FILE_BYTES = 256 * 1024  # a material file is ~1 KB (a calibrated one with residuals ~20 KB)
# fab's inputs, here so that every limit is in one place: a program of the largest plate is ~30 MB
MAX_PROGRAM_FILE_BYTES = 512 * MiB
MAX_JOURNAL_FILE_BYTES = 1024 * MiB  # and its journal (an "ok" record per line) and plate log


def beam_size_problem(voxels: int, layers: int) -> str | None:
    """Why a beam of ``voxels`` x ``layers`` is beyond the limits, or None (a design file's beam)."""
    if voxels > MAX_VOXELS:
        return f"{voxels} voxels: voxfab compiles at most {MAX_VOXELS} per beam (docs/limits.md)"
    if layers > MAX_LAYERS:
        return f"{layers} layers: at most {MAX_LAYERS} (docs/limits.md)"
    return None


def size_text(n_bytes: int) -> str:
    """``1 MB`` / ``256 KB`` / ``12 bytes`` for a message."""
    if n_bytes >= MiB:
        return f"{n_bytes / MiB:.3g} MB"
    if n_bytes >= 1024:
        return f"{n_bytes / 1024:.3g} KB"
    return f"{n_bytes} bytes"
