"""A case as a complete mission file: its base mission with the case's seed, estimator, backend, ground
and fault written in, so `executive run` or `executive campaign --case` flies exactly that case.

Protocol backends (asctec, mavlink) fly the base mission's simulator behind their emulator: the sim
parameters move to `backend.params.emulator.sim`.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from executive.campaign.sampler import Case
from executive.campaign.spec import Campaign
from executive.mission.model import Mission, load_mission


@dataclass(frozen=True)
class BaseMission:
    """A base mission file: its text (parsed), its validated model, its path for ground regions."""

    path: Path
    document: dict[str, Any]
    mission: Mission

    @property
    def path_xy(self) -> list[tuple[float, float]]:
        start = tuple(getattr(self.mission.backend.params, "start_xy_m", (0.0, 0.0)))
        return [start] + [tuple(w.xy_m) for w in self.mission.mission.waypoints]


def load_bases(campaign: Campaign) -> list[BaseMission]:
    """The campaign's base missions, each validated; they must fly on the simulator."""
    bases = []
    for choice in campaign.missions:
        path = Path(choice.path)
        mission = load_mission(path)
        if mission.backend.name != "sim":
            raise ValueError(f"{path}: a campaign's base mission must use the sim backend, "
                             f"not {mission.backend.name!r}")
        bases.append(BaseMission(path, yaml.safe_load(path.read_text(encoding="utf-8")), mission))
    return bases


def case_document(campaign: Campaign, base: BaseMission, case: Case) -> dict[str, Any]:
    """The case's mission as a YAML-ready mapping."""
    doc = copy.deepcopy(base.document)
    doc["seed"] = case.seed
    doc["estimator"] = _estimator_section(doc.get("estimator") or {"name": "mocap"}, case)
    sim = dict((doc.get("backend") or {}).get("params") or {})
    if case.fault is not None and case.fault.target == "sim":
        sim["faults"] = list(sim.get("faults") or []) + [case.fault.entry]
    doc["backend"] = ({"name": "sim", "params": sim} if case.backend == "sim"
                      else {"name": case.backend, "params": {"emulator": {"sim": sim}}})
    if case.fault is not None and case.fault.target == "estimator":
        doc["estimator_faults"] = list(doc.get("estimator_faults") or []) + [case.fault.entry]
    if case.ground is not None:
        world = doc.setdefault("world", {}) or {}
        ground = dict(world.get("ground") or {})
        ground.update(texture=case.ground, seed=case.ground_seed)
        world["ground"] = ground
        doc["world"] = world
    if campaign.max_time_s is not None:
        doc["max_time_s"] = campaign.max_time_s
    return doc


def _estimator_section(base: dict[str, Any], case: Case) -> dict[str, Any]:
    choice = case.estimator
    params = dict(base.get("params") or {}) if base.get("name") == choice.name else {}
    params.update(choice.params or {})
    return {"name": choice.name, "params": params} if params else {"name": choice.name}


def case_text(campaign: Campaign, campaign_path: Path, base: BaseMission, case: Case) -> str:
    """The case's mission file text, with a header saying where it came from."""
    fault = case.fault
    what = (f"{fault.label} magnitude {fault.magnitude:g} at {fault.start_s:g} s" if fault else "no fault")
    header = (f"# Case {case.case_id} of campaign {campaign.name} ({campaign_path}, seed {campaign.seed}):\n"
              f"# base mission {base.path}, estimator {case.estimator.name}, backend {case.backend}, {what}.\n")
    body = yaml.safe_dump(case_document(campaign, base, case), sort_keys=False, default_flow_style=None, width=110)
    return header + body
