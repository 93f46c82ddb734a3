"""The edit engine: ROI, initialization, the adaptive global-local SDS loop, checkpoints and run reports.

>>> from gaussedit.edit import load_edit_config, run_edit          # doctest: +SKIP
>>> config = load_edit_config("mock", roi="box:-1,-1,0,1,1,2", prompt="a red sphere")
>>> result = run_edit("scene.ply", config, out_dir="run/")

See ``docs/editing.md``.
"""

from gaussedit.edit.config import (
    DensifyConfig,
    EditConfig,
    EditPipelineConfig,
    EvaluationConfig,
    LearningRates,
    PiecewiseValue,
    PreviewConfig,
    PromptConfig,
    RegularizerSchedule,
    TimestepSchedule,
    ViewConfig,
    edit_config_from_dict,
    edit_config_from_mapping,
    load_edit_config,
    object_from_prompt,
)
from gaussedit.edit.engine import EditEngine, EditInterrupted, EditResult, check_out_dir, run_edit
from gaussedit.edit.initialize import EditInit, InitConfig, initialize_edit
from gaussedit.edit.prompting import EditPrompts, build_prompts
from gaussedit.run.checkpoint import (
    CheckpointError,
    DamagedCheckpoint,
    latest_checkpoint,
    load_checkpoint,
    resume_checkpoint,
)
from gaussedit.run.folder import list_checkpoints
from gaussedit.scene.roi import (
    ROI,
    AxisAlignedBox,
    OrientedBox,
    RoiSplit,
    Sphere,
    parse_roi,
    roi_from_mapping,
    split_scene,
)

__all__ = [
    "ROI",
    "AxisAlignedBox",
    "CheckpointError",
    "DamagedCheckpoint",
    "DensifyConfig",
    "EditConfig",
    "EditEngine",
    "EditInit",
    "EditInterrupted",
    "EditPipelineConfig",
    "EditPrompts",
    "EditResult",
    "EvaluationConfig",
    "InitConfig",
    "LearningRates",
    "OrientedBox",
    "PiecewiseValue",
    "PreviewConfig",
    "PromptConfig",
    "RegularizerSchedule",
    "RoiSplit",
    "Sphere",
    "TimestepSchedule",
    "ViewConfig",
    "build_prompts",
    "check_out_dir",
    "edit_config_from_dict",
    "edit_config_from_mapping",
    "initialize_edit",
    "latest_checkpoint",
    "list_checkpoints",
    "load_checkpoint",
    "resume_checkpoint",
    "load_edit_config",
    "object_from_prompt",
    "parse_roi",
    "roi_from_mapping",
    "run_edit",
    "split_scene",
]
