"""TorchRL transforms for plume tracing: observable state, (o, a) history, standard stack, privileged source offset."""

from plume_rl.transforms.observation import (
    EXTRA_FEATURES,
    OBSERVATION_FEATURES,
    ObservationActionHistory,
    PlumeFeatures,
    check_extra_features,
    feature_scales,
    observation_features,
    stack_kwargs,
    standard_transforms,
)
from plume_rl.transforms.privileged import SOURCE_OFFSET_KEY, SourceOffset

__all__ = [
    "EXTRA_FEATURES",
    "OBSERVATION_FEATURES",
    "SOURCE_OFFSET_KEY",
    "ObservationActionHistory",
    "PlumeFeatures",
    "SourceOffset",
    "check_extra_features",
    "feature_scales",
    "observation_features",
    "stack_kwargs",
    "standard_transforms",
]
