"""Expert demonstrations on disk, in TorchRL replay-buffer storage.

:func:`collect_demonstrations` rolls a policy (typically the DP expert) out in the batched env under the standard
observation stack and writes every finished episode, as one contiguous trajectory, into a
:class:`~torchrl.data.LazyMemmapStorage` on disk. :func:`load_demonstrations` reopens it, memory-mapped, as a
:class:`~torchrl.data.TensorDictReplayBuffer`; :func:`extend_buffer` copies it into a training buffer that later also
receives online data.

A demonstration directory holds::

    <path>/demos.json     metadata (format, expert, scenario, transforms, counts, keys and shapes)
    <path>/storage/       the LazyMemmapStorage: one memmap file per key, TensorDict's meta.json and
                          torchrl's storage_metadata.json (written by ``storage.dumps``)

Every transition carries the trajectory id ``"episode"`` (int64, one scalar per transition): ``-1, -2, ...`` in the
order the episodes finished. The ids are negative so that they never equal the ids TorchRL gives online data later
(``("collector", "traj_ids")`` and ``TrajCounter`` count from 0, and restart at 0 for every new collector), so a
:class:`~torchrl.data.SliceSampler` over a buffer holding both never joins an expert episode to an online one.
"""

from plume_rl.demos.collect import DemoInfo, collect_demonstrations
from plume_rl.demos.store import (
    DEMO_FORMAT,
    DEMO_VERSION,
    METADATA_FILE,
    STORAGE_DIR,
    TRAJ_KEY,
    extend_buffer,
    load_demonstrations,
    read_demonstrations,
    read_metadata,
)

__all__ = [
    "DEMO_FORMAT",
    "DEMO_VERSION",
    "METADATA_FILE",
    "STORAGE_DIR",
    "TRAJ_KEY",
    "DemoInfo",
    "collect_demonstrations",
    "extend_buffer",
    "load_demonstrations",
    "read_demonstrations",
    "read_metadata",
]
