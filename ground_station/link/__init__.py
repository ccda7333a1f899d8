"""Ground-side MAVLink client library: connection (signing, .tlog), plan transfer, commands, parameters."""

from ground_station.link.connection import (
    DEFAULT_FAULT_URL,
    DEFAULT_VEHICLE_URL,
    GroundConnection,
    LinkError,
)
from ground_station.link.operations import (
    FAILURE_TYPES,
    CommandOutcome,
    abort,
    arm,
    command_long,
    inject_failure,
    param_get,
    param_list,
    param_set,
    resume,
    start_mission,
    surface,
)
from ground_station.link.tlog import TlogWriter
from ground_station.link.transfer import (
    PlanRejectedError,
    UploadResult,
    cancel_upload,
    download_plan,
    prepare_upload,
    upload_plan,
)

__all__ = [
    "DEFAULT_FAULT_URL",
    "DEFAULT_VEHICLE_URL",
    "FAILURE_TYPES",
    "CommandOutcome",
    "GroundConnection",
    "LinkError",
    "PlanRejectedError",
    "TlogWriter",
    "UploadResult",
    "abort",
    "arm",
    "cancel_upload",
    "command_long",
    "download_plan",
    "inject_failure",
    "param_get",
    "param_list",
    "param_set",
    "prepare_upload",
    "resume",
    "start_mission",
    "surface",
    "upload_plan",
]
