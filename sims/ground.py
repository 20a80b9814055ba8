"""Ground robots (Pioneer 3-DX). Owned by issue 5."""

import msgspec


class UgvParams(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    model: str = "mobilesim"
