"""The schedules as artefacts: ``schedules/<kernel>_p<P>.txt`` (a listing in the
style of the paper's Procedures) and ``.json`` (every slot, as data)."""

from __future__ import annotations

from collections.abc import Sequence

from spatialgen.emit.base import render_template
from spatialgen.emit.body import scheduled_name
from spatialgen.emit.unit import Emission, Unit


def render_listings(units: Sequence[Unit]) -> Emission:
    """The listing and the JSON of every schedule of ``units``."""
    files: dict[str, str] = {}
    for u in units:
        for s in u.schedules:
            name = scheduled_name(u.costed.kernel, s.P)
            files[f"schedules/{name}.txt"] = render_template(
                "scheduled", "listing.txt.jinja", "#", lines=s.listing().splitlines()
            )
            files[f"schedules/{name}.json"] = s.to_json() + "\n"
    return Emission(files, [])
