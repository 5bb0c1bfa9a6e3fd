"""TorchRL transforms for plume tracing: the paper's observable state, (o, a) history, the standard stack."""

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

__all__ = [
    "EXTRA_FEATURES",
    "OBSERVATION_FEATURES",
    "ObservationActionHistory",
    "PlumeFeatures",
    "check_extra_features",
    "feature_scales",
    "observation_features",
    "stack_kwargs",
    "standard_transforms",
]
