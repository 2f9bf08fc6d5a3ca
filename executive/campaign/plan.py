"""A loaded campaign ready to fly: its base missions, its cases as mission files, its identity.

Loading checks everything that can be checked before a flight: the campaign file, every base
mission, and that each estimator's first cases make valid missions on every backend named.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

from executive.campaign.materialise import BaseMission, case_text, load_bases
from executive.campaign.results import fingerprint
from executive.campaign.sampler import Case, sample_case
from executive.campaign.spec import Campaign, load_campaign
from executive.mission.model import load_mission_text
from executive.mission.schema import MissionError


@dataclass(frozen=True)
class CaseJob:
    """A case with everything its worker needs: the mission text and the run folder to write."""

    case: Case
    mission_name: str
    text: str
    run_dir: Path


class CampaignPlan:
    """The cases of one campaign file."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.campaign: Campaign = load_campaign(self.path)
        self.bases: list[BaseMission] = load_bases(self.campaign)
        self._paths_xy = [base.path_xy for base in self.bases]
        self.identity = {"name": self.campaign.name, "file": str(self.path.resolve()),
                         "fingerprint": fingerprint([self.path] + [b.path for b in self.bases])}
        self._check_cases()

    def case(self, case_id: int) -> Case:
        if not 0 <= case_id < self.campaign.count:
            raise ValueError(f"{self.path}: no case {case_id} (the campaign has cases 0 to {self.campaign.count - 1})")
        return sample_case(self.campaign, case_id, self._paths_xy)

    def text(self, case: Case) -> str:
        return case_text(self.campaign, self.path, self.bases[case.mission_index], case)

    def job(self, case_id: int, out_dir: Path) -> CaseJob:
        case = self.case(case_id)
        return CaseJob(case, self.bases[case.mission_index].mission.name, self.text(case),
                       Path(out_dir) / "cases" / f"{case_id:05d}")

    def selected_ids(self, limit: int | None = None, estimator: str | None = None) -> list[int]:
        """Case ids of one estimator's block (or all), the first `limit` of them."""
        ids, start = [], 0
        names = [e.name for e in self.campaign.estimators]
        if estimator is not None and estimator not in names:
            raise ValueError(f"{self.path}: no estimator {estimator!r} in the campaign (it has: {', '.join(names)})")
        for choice in self.campaign.estimators:
            if estimator is None or choice.name == estimator:
                ids.extend(range(start, start + choice.cases))
            start += choice.cases
        return ids if limit is None else ids[:limit]

    def _check_cases(self) -> None:
        """The first case of each estimator and base mission, on each backend, must be a valid mission."""
        start = 0
        for choice in self.campaign.estimators:
            for j in range(min(choice.cases, len(self.bases))):
                case = self.case(start + j)
                for backend in self.campaign.backends:
                    probe = replace(case, backend=backend.name)
                    try:
                        load_mission_text(self.text(probe), f"case {probe.case_id}", self.path.parent)
                    except MissionError as exc:
                        raise ValueError(f"{self.path}: estimator {choice.name} on backend {backend.name} with "
                                         f"{self.bases[case.mission_index].path.name} makes a bad mission: "
                                         f"{exc.key_path}: {exc.reason}") from None
            start += choice.cases
