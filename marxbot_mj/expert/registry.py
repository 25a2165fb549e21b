"""The named experts (docs/EXPERT.md), as data: each is a recipe of the laws in this package,
registered by name, as dm_control's suite registers its tasks. A new expert is one
`register(NamedExpert(...))`; the episode asks for one by name (`EpisodeConfig.expert`).

A recipe does not know the task; the task says whether its goal is the docking pose in the
station's cavity (`docking`), where the paper's law reverses into the cavity and ours also
detours round the station, follows the corridor between the arms and searches on a blank scan.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from marxbot_mj.expert.config import ExpertConfig
from marxbot_mj.registry import Registry


@dataclass(frozen=True)
class NamedExpert:
    name: str
    help: str  # one line for people
    plans: bool  # ours that plans round the station (`expert.smooth`); else Park-Kuipers alone
    detour: bool = False  # Park-Kuipers' detour round the station when docking ('clearance')
    back_off: bool = True  # backs off from a stall beside the goal and comes in again
    replan: bool = False  # plans afresh from the present pose every control step
    aligning: bool = False  # the near-goal law that barely steers towards the goal's axis
    # Why its command at a state depends on what it did before (a DAgger relabel cannot see
    # that memory); None: its command depends on the state alone.
    memory: str | None = None

    def config(self, docking: bool) -> ExpertConfig:
        """Its parameters on a task whose goal is (`docking`) or is not the docking pose."""
        if not self.plans:
            ours = self.detour and docking
            return ExpertConfig(reverse_gear=docking, detour=ours, reverse_when_facing=ours)
        from marxbot_mj.expert.smooth import smooth_config

        return smooth_config(
            docking, back_off=self.back_off, replan_every=int(self.replan), aligning=self.aligning
        )


_BACK_OFF = "its back-off from a stall beside the goal"
EXPERTS: Registry[NamedExpert] = Registry("expert")
get, names = EXPERTS.get, EXPERTS.names


def register(expert: NamedExpert) -> NamedExpert:
    if expert.memory is None and expert.plans and expert.back_off:
        expert = dataclasses.replace(expert, memory=_BACK_OFF)
    return EXPERTS.register(expert)


def memory_experts() -> dict[str, str]:
    """The experts whose command hangs on their memory of the run, with the reason."""
    return {e.name: e.memory for e in EXPERTS if e.memory}


for _expert in (
    NamedExpert("paper", "the paper's law", plans=False),
    NamedExpert("clearance", "ours: the paper's law that detours round the station (Task 1)",
                plans=False, detour=True),
    NamedExpert("smooth", "ours: plans round the station, stops at the goal with a smooth law, "
                "searches on a blank scan", plans=True),
    NamedExpert("steady", "'smooth' without the back-off", plans=True, back_off=False),
    NamedExpert("replanning", "'smooth' planning afresh every step (labels a memoryless "
                "learner can fit: Task 2)", plans=True, replan=True),
    NamedExpert("aligning", "'replanning' without the back-off, barely steering to the goal's "
                "axis near it (a learner's control head)", plans=True, back_off=False,
                replan=True, aligning=True),
):  # fmt: skip
    register(_expert)
DEFAULT_EXPERT = "smooth"  # the best: docs/EXPERT.md
