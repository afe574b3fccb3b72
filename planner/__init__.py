"""CasADi trajectory smoother: arrays in, a flyable Trajectory out (DESIGN 5, docs/planner.md).

    cfg = PlannerConfig.from_params(vlc.params.profile("physical"))
    traj = Planner(cfg).plan(pos_m, vel_m_s, home_m, slots_left, wish_vel_m_s=v_wish)
    pos, vel, acc = traj.sample(0.05)
"""

from planner.config import PlannerConfig
from planner.errors import PlannerError
from planner.planner import Planner
from planner.trajectory import Trajectory

__all__ = ["Planner", "PlannerConfig", "PlannerError", "Trajectory"]
