"""The aerobasic dialect object under its former name, kept for fab/workflow.py (``SPEC``).

Delete with fab/workflow.py; new code uses ``fab.emit.dialect.AEROBASIC`` and ``fab.emit.emit_program``.
"""

from fab.emit.dialect import AEROBASIC

SPEC = AEROBASIC
