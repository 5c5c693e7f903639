"""bladevib_ros: vision-based vibration measurement of wind-turbine blades from a UAV."""

__version__ = "0.1.0"
