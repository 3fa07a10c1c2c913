"""Survival of a pushed robot (:class:`RestCriteria`, :class:`RestMonitor`): defined in
:mod:`hidyn.experiments.rest`, where the push scenario uses it too; re-exported here for the
studies."""

from __future__ import annotations

from hidyn.experiments.rest import RestCriteria, RestMonitor

__all__ = ["RestCriteria", "RestMonitor"]
