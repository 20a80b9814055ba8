"""Scripted velocity-command source. Owned by issue 4."""

import msgspec


class ScriptedParams(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    segments: list[dict] = []
