"""One controller for every scenario: a declarative task stack (`tb_core.config`) run in named phases."""

from tb_core.controller.controller import Controller
from tb_core.controller.proximity import Proximity
from tb_core.controller.report import StepReport, TaskReport

__all__ = ["Controller", "Proximity", "StepReport", "TaskReport"]
