"""Former home of the emitters' state walker; the number format lives in fab/emit/dialect.py now.

Kept only for ``fab.workflow.resume_preamble`` (``from fab.emit._walk import fmt_num``); delete it
with that function.
"""

from fab.emit.dialect import fmt_num

__all__ = ["fmt_num"]
