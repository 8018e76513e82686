"""Missions: YAML segment files -> one continuous reference trajectory, validated before flight.

    mission = load_mission("config/missions/circle.yaml", params)   # MissionError on any fault
    traj = mission.trajectory()        # a control.reference.Trajectory, paper frame
    tabulate(traj, params, "flatness", mission.duration_s + lookahead_s, dt_s)  # a flight: WindowedReference
    mission.segment_at(t_s)            # (index, name) for status and logs
    placed = place_mission(mission, position_ned_m, heading_ned_rad)  # where the vehicle starts

Schema, frames and guarantees: docs/missions.md.
"""
from offboard.mission.mission import (SEGMENT_TYPES, Geofence, Limits, Mission, MissionSegment,
                                      MissionTrajectory, load_mission, mission_from_text)
from offboard.mission.placement import PlacedMission, PlacedTrajectory, place_mission
from offboard.mission.yaml_lines import MissionError

__all__ = ["Mission", "MissionSegment", "MissionTrajectory", "Geofence", "Limits", "MissionError",
           "load_mission", "mission_from_text", "SEGMENT_TYPES", "PlacedMission", "PlacedTrajectory",
           "place_mission"]
