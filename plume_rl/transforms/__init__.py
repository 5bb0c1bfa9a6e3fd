"""TorchRL transforms for plume tracing: the paper's observable state, (o, a) history, the standard stack."""

from plume_rl.transforms.observation import (
    OBSERVATION_FEATURES,
    ObservationActionHistory,
    PlumeFeatures,
    feature_scales,
    standard_transforms,
)

__all__ = [
    "OBSERVATION_FEATURES",
    "ObservationActionHistory",
    "PlumeFeatures",
    "feature_scales",
    "standard_transforms",
]
