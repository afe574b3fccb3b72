"""The last word (companion.landing.secure): a vehicle holding is acceptable only while the
companion is alive and waiting for a pilot; when the wait ends (mission.handback_timeout_s),
the vehicle goes to the autopilot's RTL, unless a pilot flies it in a stick mode. Checked on
the vehicle's own heartbeat, seen by a ground station (issue 21, the invariant)."""

from __future__ import annotations

import pytest

from companion.vehicle import ARDUPILOT, PX4

from .flights import fly, wait_slot

pytestmark = pytest.mark.integration


async def test_land_at_end_false_holds_for_a_pilot_then_hands_over_to_rtl(tmp_path):
    seen = []

    async def keep(comp, gcs):
        seen.append(gcs)

    result, comp, _ = await fly(tmp_path, flavor="ardupilot", slots=3, gcs=True, during=keep,
                                cfg={"mission": {"land_at_end": False, "handback_timeout_s": 5.0}})
    kinds = [e["event"] for e in comp.events]
    assert result.mission_complete and kinds.index("mission_complete_holding") < kinds.index("handed_over")
    ho = result.summary["handed_over"]
    assert ho["action"] == "handed_over" and ho["mode"] == "RTL" and ho["from_mode"] == "GUIDED"
    assert seen[0].modes[-1] == ARDUPILOT.rtl_mode  # the vehicle itself says RTL
    # held at home 5 mission s first: the hand-over came after the hand-back time-out
    t = {e["event"]: e["t_s"] for e in comp.events}
    assert t["handed_over"] - t["mission_complete_holding"] >= 5.0


@pytest.mark.parametrize(("flavor", "pilot_mode", "left"), [
    ("px4", PX4.hold_mode, False),  # AUTO.LOITER: holds by itself, nobody flies it
    ("ardupilot", 2, True),  # ALT_HOLD: a stick mode, the pilot flies it
])
async def test_a_pilot_who_never_hands_back(tmp_path, flavor, pilot_mode, left):
    """The pilot takes over mid-mission and never hands back: after the hand-back time-out the
    companion ends; in a hold mode the vehicle goes to RTL, in a stick mode it stays with the
    pilot (one line and an event either way)."""
    seen = []

    async def take_over(comp, gcs):
        seen.append(gcs)
        await wait_slot(comp, 2)
        await gcs.switch_to(pilot_mode)

    result, _comp, _ = await fly(tmp_path, flavor=flavor, slots=8, gcs=True, during=take_over,
                                cfg={"mission": {"handback_timeout_s": 5.0}})
    fl = PX4 if flavor == "px4" else ARDUPILOT
    assert "not handed back within mission.handback_timeout_s = 5 s" in result.abort_reason
    ho = result.summary["handed_over"]
    gcs = seen[0]
    if left:
        assert ho["action"] == "left_to_pilot" and fl.is_mode(gcs.modes[-1], pilot_mode)
    else:
        assert ho["action"] == "handed_over" and fl.is_mode(gcs.modes[-1], fl.rtl_mode)
    assert gcs.state.armed  # in the air, with the pilot or the autopilot's RTL
