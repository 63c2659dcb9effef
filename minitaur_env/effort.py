"""Human-effort accounting: what the paper counts (falls, stand-ups, manual resets, time spent resetting)."""

from __future__ import annotations

from dataclasses import asdict, dataclass


@dataclass
class HumanEffort:
    """Counters of the events that cost time or a person's help, since the env was made.

    :param falls: episodes that ended in a fall, and falls while the robot was halted by the edge (``edge_halt_s``)
    :param stand_ups: runs of the stand-up controller
    :param stand_up_failures: runs that did not get the robot upright
    :param manual_resets_out_of_workspace: a person carried the robot back into the workspace
    :param manual_resets_stuck: a person put the robot upright because the stand-up failed
    :param boundary_truncations: episodes ended early near the workspace boundary
    :param time_limit_truncations: episodes ended by the time limit
    :param task_switches: resets at which the scheduler changed the task
    :param stand_up_time_s: time spent by the stand-up controller (s)
    :param manual_reset_time_s: time spent on manual resets (s)
    :param link_losses: episodes ended because the robot's state or pose went stale or it was emergency-stopped,
        and resets interrupted by one (hardware)
    :param link_restore_time_s: time an operator took to restore a link lost between episodes, or to clear an
        emergency stop (s, hardware)
    :param edge_halts: resets that brought the robot to rest after the band stopped it by the edge (no person)
    :param edge_halt_time_s: time those took (s), the walks in included
    :param edge_walk_ins: halts after which the scripted trot walked the robot back in (``edge_walk_in_s``)
    """

    falls: int = 0
    stand_ups: int = 0
    stand_up_failures: int = 0
    manual_resets_out_of_workspace: int = 0
    manual_resets_stuck: int = 0
    boundary_truncations: int = 0
    time_limit_truncations: int = 0
    task_switches: int = 0
    stand_up_time_s: float = 0.0
    manual_reset_time_s: float = 0.0
    link_losses: int = 0
    link_restore_time_s: float = 0.0
    edge_halts: int = 0
    edge_halt_time_s: float = 0.0
    edge_walk_ins: int = 0

    @property
    def manual_resets(self) -> int:
        return self.manual_resets_out_of_workspace + self.manual_resets_stuck

    @property
    def reset_time_s(self) -> float:
        """All the time spent between episodes: standing up, manual resets, restoring a lost link, halts by the edge."""
        return self.stand_up_time_s + self.manual_reset_time_s + self.link_restore_time_s + self.edge_halt_time_s

    def as_dict(self) -> dict[str, float]:
        return {**asdict(self), "manual_resets": self.manual_resets, "reset_time_s": self.reset_time_s}
