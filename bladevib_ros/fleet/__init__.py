"""Fleet: a catalogue of inspections, batch analysis on Dask, sister-blade and baseline alarms.

:mod:`~bladevib_ros.fleet.catalogue` (SQLite or any SQLAlchemy database), :mod:`~bladevib_ros.fleet.alarms`
(the statistics, pure), :mod:`~bladevib_ros.fleet.report` and
:mod:`~bladevib_ros.fleet.html` (fleet.json, fleet.html),
:mod:`~bladevib_ros.fleet.runner` (Dask distributed) and
:mod:`~bladevib_ros.fleet.task` (one inspection on a worker).
"""
