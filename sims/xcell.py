"""X-Cell .60 helicopter (Gavrilets), models/xcell.md. Owned by issue 4."""

import msgspec


class XCellParams(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    constant_rotor_speed: bool = False
