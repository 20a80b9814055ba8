"""X-Cell adaptation stage (PID cascade). Owned by issue 4."""

import msgspec


class XCellCascadeParams(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    period: float = 0.005
