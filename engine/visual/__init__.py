"""The visual branch: human removal, robot rendering, occlusion-aware blending, metrics
(docs/visual.md)."""

from .removal import (ObjectLayer, RemovalInput, dilate, get_inpainter, register_inpainter,
                      remove_human)
from .robot import blend, frame_states, render_robot, robot_geoms
from .run import RenderError, read_masks, run_render

__all__ = ["ObjectLayer", "RemovalInput", "RenderError", "blend", "dilate", "frame_states",
           "get_inpainter", "read_masks", "register_inpainter", "remove_human",
           "render_robot", "robot_geoms", "run_render"]
