"""The lab vocabulary the language tests use (state, entities, lets and events of
static/scenarios/lab.toml), written out so these tests do not depend on the scenario loader."""

from core.vocabulary import Vocabulary

ENTS = ("obj1", "obj2", "dep1", "dep2", "cone1", "cone2")
LAB = Vocabulary(
    state=("x", "y", "theta", "d", "z", "beta"),
    heading="theta",
    entities=tuple((e, ("x", "y", "z")) for e in ENTS),
    lets=(
        ("d_obj", "dist(obj1)"),
        ("theta_obj", "bearing(obj1)"),
        ("d_dep", "dist(dep1)"),
        ("theta_dep", "bearing(dep1)"),
        ("d_obj2", "dist(obj2)"),
        ("theta_obj2", "bearing(obj2)"),
        ("d_dep2", "dist(dep2)"),
        ("theta_dep2", "bearing(dep2)"),
    ),
    events=("pick",),
)
