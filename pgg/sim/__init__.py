"""Scenario simulation: robot recordings on any OSM map, with their ground truth."""

from pgg.sim.config import ScenarioConfig, config_from_json, with_overrides
from pgg.sim.recording import read_recording, write_recording
from pgg.sim.scenario import TRUTH_KEYS, Recording, simulate

__all__ = ["TRUTH_KEYS", "Recording", "ScenarioConfig", "config_from_json", "read_recording",
           "simulate", "with_overrides", "write_recording"]
