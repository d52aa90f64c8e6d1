"""What the preview remembers per object: the record of its slot swaps and the last message.

The record, JSON in ``ob["prt_preview"]``: ``{"slots": [{"link", "object_material", "original",
"preview"}, …], "added_slot": bool, "fallback": bool}``, one entry per material slot, enough for
turning the preview off to put every slot back exactly.
"""

from __future__ import annotations

import json

import bpy

RECORD_KEY = "prt_preview"

# Object name → message of the last refresh (EEVEE limit fallbacks, missing materials, …).
messages: dict[str, str] = {}


def record(ob) -> dict | None:
    """The preview's record of ``ob``'s slots (``ob["prt_preview"]``), None when it shows none."""
    raw = ob.get(RECORD_KEY)
    if not raw:
        return None
    try:
        return json.loads(str(raw))
    except ValueError:
        return None


def store_record(ob, entry: dict) -> None:
    ob[RECORD_KEY] = json.dumps(entry)


def preview_materials(ob):
    """The preview materials ``ob``'s record names (those that still exist)."""
    entry = record(ob) or {"slots": []}
    return [m for m in (bpy.data.materials.get(e["preview"]) for e in entry["slots"]) if m is not None]
