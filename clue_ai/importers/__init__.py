"""Importers: convert real recordings (the FAILURE dataset, ROS bags, plain folders) into the native format.

Each source module scans its input into an :class:`ImportPlan`; :func:`execute` writes the plan with
:class:`clue_ai.data.DatasetWriter` and returns an :class:`ImportSummary`.
"""

from clue_ai.importers.common import ImportPlan, ImportSummary, Job, execute

__all__ = ["ImportPlan", "ImportSummary", "Job", "execute"]
