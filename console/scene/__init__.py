"""The 3-D lab in viser (console.scene.view.SceneView): floor, walls, entities (draggable), the Stretch, its
trail, goals and CBF level sets. Modules: ``view`` (SceneView, the composition and the per-frame update),
``lab`` (the static lab), ``entities`` (EntityLayer: bodies, labels, drags), ``rings`` (RingLayer: the level
sets), ``geometry`` (which predicates are rings, which gauges), ``robots`` (the Stretch: primitives or
URDF), ``shapes`` (colours, meshes)."""

from console.scene.entities import HANDLE_MIN_SCALE, LABEL_CLEARANCE_M, LABEL_STACK_M, drag_readout
from console.scene.geometry import analyse_formula
from console.scene.shapes import (
    AMBER,
    BLUE,
    FLOOR,
    GREEN,
    GREY,
    HIGHLIGHT,
    RED,
    RING_CONTRAST_MIN,
    contrast_ratio,
    slack_colour,
)
from console.scene.view import SceneView

__all__ = ["AMBER", "BLUE", "FLOOR", "GREEN", "GREY", "HANDLE_MIN_SCALE", "HIGHLIGHT", "LABEL_CLEARANCE_M",
           "LABEL_STACK_M", "RED", "RING_CONTRAST_MIN", "SceneView", "analyse_formula", "contrast_ratio",
           "drag_readout", "slack_colour"]
