"""The hand model as data: chains, joints with 3-D axes, segments (:mod:`.structure`), the model file's
``[chains]`` tables (:mod:`.file`) and model exchange (:mod:`.export`)."""

from .export import hand_to_mjcf, hand_to_urdf, to_mjcf, to_urdf
from .file import as_model, load_hand_model, model_from_parameters
from .structure import Chain, ChainGroup, Joint, Model, Segment

__all__ = ["Chain", "ChainGroup", "Joint", "Model", "Segment", "as_model", "load_hand_model", "model_from_parameters", "hand_to_mjcf", "hand_to_urdf", "to_mjcf", "to_urdf"]
