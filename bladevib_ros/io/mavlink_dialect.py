"""pymavlink with the ArduPilot dialect in MAVLink 2, for every module that parses or speaks MAVLink.

``MAVLINK20=1`` is set before pymavlink's import (its dialect is chosen then) so that every
connection speaks MAVLink 2 (signing, message ids > 255); ``mavlink`` is the dialect module.
"""
import os

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

mavutil.set_dialect("ardupilotmega")  # re-selects v2.0 even if mavutil was imported before
mavlink = mavutil.mavlink
