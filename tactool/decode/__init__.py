"""Message objects -> numpy, one registry keyed by message type. Malformed messages raise MessageError."""

from tactool.decode.check import MessageError
from tactool.decode.registry import (
    decode_image,
    decode_lowdim,
    header_stamp_ns,
    image_meta,
    is_image_type,
    lowdim_kind,
    normalize_msgtype,
    supported_types,
)
from tactool.decode.types import (
    ArraySample,
    ImageMeta,
    JointSample,
    JoySample,
    PoseSample,
    RobotSample,
    TwistSample,
    WrenchSample,
)

__all__ = [
    "ArraySample",
    "ImageMeta",
    "JointSample",
    "JoySample",
    "MessageError",
    "PoseSample",
    "RobotSample",
    "TwistSample",
    "WrenchSample",
    "decode_image",
    "decode_lowdim",
    "header_stamp_ns",
    "image_meta",
    "is_image_type",
    "lowdim_kind",
    "normalize_msgtype",
    "supported_types",
]
