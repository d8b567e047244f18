"""One controller for every scenario: a declarative task stack (`tb_core.scenario.schema`), one compiled step."""

from tb_core.collision.proximity import Proximity
from tb_core.controller.controller import Controller
from tb_core.controller.report import StepReport, TaskReport

__all__ = ["Controller", "Proximity", "StepReport", "TaskReport"]
