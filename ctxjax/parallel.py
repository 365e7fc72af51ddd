"""Data parallelism: a 1-D device mesh, batch / replicated shardings, per-host batches, multi-host start.

The training state (params, optimizer state, norm, best_params, ...) is replicated on every device;
each batch is split along its leading (row) axis over the mesh axis "batch". The train step is one
jit over the global arrays, and XLA inserts the gradient all-reduce itself.

Multi-host: every process runs the same program on the same `epoch_order`; process i feeds only
rows [i * B / P, (i + 1) * B / P) of each global batch of B rows (P processes), which land on its
own devices because the mesh lists the devices of process 0 first, then those of process 1, ...
"""
from __future__ import annotations

import os

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from configs.schema import Config

BATCH_AXIS = "batch"


def distributed_settings(cfg: Config) -> tuple[str, int, int]:
    """(coordinator_address, num_processes, process_id): each from cfg.train if set, else from the
    JAX_COORDINATOR_ADDRESS / JAX_NUM_PROCESSES / JAX_PROCESS_ID environment variables, else the
    single-process defaults ("", 1, 0)."""
    t = cfg.train
    address = t.coordinator_address or os.environ.get("JAX_COORDINATOR_ADDRESS", "")
    num_processes = t.num_processes if t.num_processes > 0 else int(os.environ.get("JAX_NUM_PROCESSES", "1"))
    process_id = t.process_id if t.process_id >= 0 else int(os.environ.get("JAX_PROCESS_ID", "0"))
    return address, num_processes, process_id


def maybe_initialize_distributed(cfg: Config) -> bool:
    """Start jax.distributed when more than one process is configured; True when it is (now or before).

    Idempotent: a second call with the same settings does nothing. Single process: a no-op. Must run
    before the first JAX computation of the process (jax.distributed refuses to start afterwards).
    """
    address, num_processes, process_id = distributed_settings(cfg)
    if num_processes <= 1:
        return False
    if jax.distributed.is_initialized():
        if (jax.process_count(), jax.process_index()) != (num_processes, process_id):
            raise RuntimeError(
                f"jax.distributed already runs as process {jax.process_index()} of {jax.process_count()}, "
                f"but the config asks for process {process_id} of {num_processes}")
        return True
    if not address:
        raise ValueError(f"{num_processes} processes configured but no coordinator address: set "
                         "train.coordinator_address or JAX_COORDINATOR_ADDRESS (host:port of process 0)")
    jax.distributed.initialize(coordinator_address=address, num_processes=num_processes, process_id=process_id)
    return True


def make_mesh(devices=None) -> Mesh:
    """1-D mesh (axis "batch") over `devices` (default: all devices of all processes), grouped by process."""
    devices = jax.devices() if devices is None else list(devices)
    devices = sorted(devices, key=lambda d: (d.process_index, d.id))
    return Mesh(np.array(devices), (BATCH_AXIS,))


def batch_sharding(mesh: Mesh) -> NamedSharding:
    """Leading (row) axis split over the mesh; every other axis whole."""
    return NamedSharding(mesh, PartitionSpec(BATCH_AXIS))


def replicated(mesh: Mesh) -> NamedSharding:
    """A full copy on every device of the mesh."""
    return NamedSharding(mesh, PartitionSpec())


def mesh_processes(mesh: Mesh) -> int:
    """Number of processes that own devices of the mesh."""
    return len({d.process_index for d in mesh.devices.flat})


def check_batch_size(batch_size: int, mesh: Mesh) -> None:
    """Refuse a global batch that does not split evenly over the devices of the mesh."""
    if batch_size % mesh.size:
        raise ValueError(f"train.batch_size {batch_size} is not divisible by the {mesh.size} devices of the mesh "
                         f"({mesh_processes(mesh)} process(es)); use a multiple of {mesh.size}")


def process_rows(batch_size: int, mesh: Mesh) -> slice:
    """The contiguous rows of a global batch of `batch_size` rows that this process feeds: part i of
    P equal parts for the i-th of the P processes of the mesh (all rows with a single process)."""
    check_batch_size(batch_size, mesh)
    processes = sorted({d.process_index for d in mesh.devices.flat})
    local = sum(d.process_index == jax.process_index() for d in mesh.devices.flat)
    if local * len(processes) != mesh.size:
        raise ValueError(f"every process needs the same number of mesh devices; this one has {local} of {mesh.size} "
                         f"over {len(processes)} processes")
    per_process = batch_size // len(processes)
    lo = processes.index(jax.process_index()) * per_process
    return slice(lo, lo + per_process)


def put_batch(batch: dict, mesh: Mesh, global_rows: int) -> dict:
    """The global batch as arrays split over the mesh, from this process's rows (process_rows) of it.

    Single process: `batch` is the whole global batch and is placed with jax.device_put. Several
    processes: `batch` holds this process's rows only, and the global arrays are assembled with
    jax.make_array_from_process_local_data (no data crosses hosts).
    """
    sharding = batch_sharding(mesh)
    rows = process_rows(global_rows, mesh)
    for k, a in batch.items():
        if a.shape[0] != rows.stop - rows.start:
            raise ValueError(f"batch[{k!r}] has {a.shape[0]} rows, this process feeds {rows.stop - rows.start} "
                             f"of the global batch of {global_rows}")
    if mesh_processes(mesh) == 1:
        return jax.device_put(batch, sharding)
    return {k: jax.make_array_from_process_local_data(sharding, np.asarray(a), (global_rows,) + a.shape[1:])
            for k, a in batch.items()}


def replicate(tree, mesh: Mesh):
    """Every leaf as a copy on every device of the mesh (the same host value on every process)."""
    sharding = replicated(mesh)
    if mesh_processes(mesh) == 1:
        return jax.device_put(tree, sharding)
    return jax.tree.map(
        lambda x: x if _is_replicated_on(x, sharding) else
        jax.make_array_from_process_local_data(sharding, np.asarray(x), np.shape(x)), tree)


def _is_replicated_on(x, sharding: NamedSharding) -> bool:
    return isinstance(x, jax.Array) and x.sharding.is_equivalent_to(sharding, x.ndim)


def abstract_replicated(tree, mesh: Mesh):
    """ShapeDtypeStructs of `tree` carrying the replicated sharding of `mesh`: the restore target of a
    checkpoint, whatever device count it was saved with."""
    sharding = replicated(mesh)
    return jax.tree.map(lambda x: jax.ShapeDtypeStruct(np.shape(x), x.dtype, sharding=sharding), tree)


def local_copy(tree):
    """Every replicated leaf as this process's own single-device copy (host-side work: validation, export)."""
    return jax.tree.map(lambda x: x.addressable_data(0) if isinstance(x, jax.Array) and not x.is_fully_addressable
                        else x, tree)
