"""Joint layouts, conversions to H36M-17, and cameras (numpy only)."""

from hdt_service.skeleton.camera import (
    Camera,
    CameraFileError,
    CameraRig,
    cameras_for,
    denormalize_screen,
    h36m_cameras,
    load_cameras,
    normalize_screen,
    save_cameras,
)
from hdt_service.skeleton.convert import Converted, h36m17_to_32, h36m32_to_17, to_h36m
from hdt_service.skeleton.layouts import (
    BODY25,
    COCO17,
    COCO18,
    H36M17,
    H36M32,
    H36M32_TO_17,
    LAYOUTS,
    Layout,
    get_layout,
)

__all__ = [
    "BODY25",
    "COCO17",
    "COCO18",
    "H36M17",
    "H36M32",
    "H36M32_TO_17",
    "LAYOUTS",
    "Camera",
    "CameraFileError",
    "CameraRig",
    "Converted",
    "Layout",
    "cameras_for",
    "denormalize_screen",
    "get_layout",
    "h36m17_to_32",
    "h36m32_to_17",
    "h36m_cameras",
    "load_cameras",
    "normalize_screen",
    "save_cameras",
    "to_h36m",
]
