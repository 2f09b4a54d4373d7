"""A study's results on disk, one JSON file per job under a key made from the job's inputs.

The key is a hash of the job's canonical JSON (sorted keys, no spaces), so the same inputs always
map to the same file: a rerun skips what is stored and a killed study resumes where it stopped. Each
file is written atomically (temp file + rename), so a killed writer leaves no half-written result;
a file torn anyway (a crash before the data reached the disk, a copy cut short) does not parse or
does not hold its own key and a result, so the store treats it as missing and the job is run again.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from design.fileio import write_atomic
from fab.errors import BadInput

KEY_CHARS = 24  # 96 bits of sha256: no collision in any grid this tool allows (<= 10^5 jobs)


def canonical_json(job: dict[str, Any]) -> str:
    """The job as canonical JSON: sorted keys, no spaces; integral floats stay floats (5.0)."""
    return json.dumps(job, sort_keys=True, separators=(",", ":"), allow_nan=False)


def job_key(job: dict[str, Any]) -> str:
    """The job's key: the first KEY_CHARS hex digits of sha256 of its canonical JSON."""
    return hashlib.sha256(canonical_json(job).encode()).hexdigest()[:KEY_CHARS]


class ResultStore:
    """Results by key under ``root/results/KEY.json``: {"key", "job", "result"}."""

    def __init__(self, root: Path | str) -> None:
        self.root = Path(root)
        self.results = self.root / "results"

    def check(self, option: str = "--store") -> None:
        """BadInput unless the store folder is a folder or can be made one (nothing is created here:
        the first result makes it)."""
        import os

        for p in (self.root, self.results):
            if p.exists() and not p.is_dir():
                raise BadInput(f"{option} {self.root}: {p} exists and is not a folder")
        probe = self.results
        while not probe.exists():
            probe = probe.parent
        if not probe.is_dir() or not os.access(probe, os.W_OK):
            raise BadInput(f"{option} {self.root}: {probe} is not a writable folder")

    def path(self, key: str) -> Path:
        return self.results / f"{key}.json"

    def load(self, key: str) -> dict[str, Any] | None:
        """The stored {"key", "job", "result"}, or None when there is none or the file is torn
        (not JSON, not UTF-8, or not a record of this key with a result)."""
        try:
            doc = json.loads(self.path(key).read_text())
        except (OSError, UnicodeDecodeError, ValueError):
            return None
        ok = isinstance(doc, dict) and doc.get("key") == key and isinstance(doc.get("result"), dict)
        return doc if ok else None

    def has(self, key: str) -> bool:
        """True when a whole result is stored under ``key`` (a torn file is not one)."""
        return self.load(key) is not None

    def get(self, key: str) -> dict[str, Any]:
        doc = self.load(key)
        if doc is None:
            raise KeyError(f"{self.path(key)}: no whole result stored")
        return doc

    def put(self, key: str, job: dict[str, Any], result: dict[str, Any]) -> Path:
        path = self.path(key)
        write_atomic(path, json.dumps({"key": key, "job": job, "result": result}, indent=1) + "\n")
        return path

    def keys(self) -> list[str]:
        return sorted(p.stem for p in self.results.glob("*.json")) if self.results.is_dir() else []
