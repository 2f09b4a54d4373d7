"""The ``key=value,...`` fault spec of a virtual firmware (``voxfab simulator serve --faults``)."""

from __future__ import annotations

import dataclasses

from fab.errors import BadInput


def parse_faults(cls: type, spec: str | None, option: str = "--faults"):
    """Build a faults dataclass from ``key=value,...`` (bare ``key`` = true); BadInput names the key."""
    if not spec:
        return cls()
    names = {f.name: f for f in dataclasses.fields(cls)}
    values: dict[str, object] = {}
    for item in filter(None, (s.strip() for s in spec.split(","))):
        key, eq, raw = item.partition("=")
        key = key.strip().replace("-", "_")
        if key not in names:
            raise BadInput(f"{option}: unknown fault {key!r} (known: {', '.join(names)})")
        kind = str(names[key].type)
        raw = raw.strip()
        try:
            if "bool" in kind:
                if eq and raw.lower() not in ("1", "0", "true", "false", "yes", "no", "on", "off"):
                    raise ValueError
                values[key] = (not eq) or raw.lower() in ("1", "true", "yes", "on")
            elif "int" in kind:
                values[key] = int(raw)
                if values[key] < 0:  # seeds, line and command numbers are counts
                    raise ValueError
            elif "float" in kind:
                rate = float(raw)
                if not 0.0 <= rate <= 1.0:
                    raise ValueError
                values[key] = rate
            else:
                values[key] = raw
        except ValueError:
            raise BadInput(f"{option}: fault {key}: bad value {raw!r} ({kind})") from None
    return cls(**values)
