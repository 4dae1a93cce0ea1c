"""Feasibility check of a mission on a vehicle profile (``chua-mission check``).

``run_check(mission, profile) -> CheckReport``; ``report.ok`` gates ``fly``.
"""

from chua_mission.check.report import CheckReport, CheckResult, Status, Where
from chua_mission.check.run import run_check

__all__ = ["CheckReport", "CheckResult", "Status", "Where", "run_check"]
