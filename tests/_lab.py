"""The lab vocabulary the language tests use: read from static/scenarios/lab.toml, so it cannot drift
from the scenario the console runs (a hand-written copy once lacked z_obj, z_obj2, z_dep, z_dep2)."""

from pathlib import Path

from sim2d.robot.scenario import load_scenario

LAB_TOML = Path(__file__).resolve().parent.parent / "static" / "scenarios" / "lab.toml"
LAB = load_scenario(LAB_TOML).vocabulary
ENTS = LAB.entity_names
