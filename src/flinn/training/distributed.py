"""Data-parallel training under ``torchrun``: the process group and what its ranks share.

``torchrun --nproc-per-node P -m flinn.cli train ...`` starts P copies of flinn with the
environment variables ``RANK``, ``WORLD_SIZE`` and ``LOCAL_RANK`` (and the rendezvous
address). :func:`session` sees them and joins the process group: gloo on the CPU, NCCL
when the run's device is CUDA (each process on ``cuda:LOCAL_RANK``). Without them it yields
None and training runs exactly as it always has.

How the ranks train one model (see :mod:`~flinn.training.trainer`):

* **One batch, split.** Every rank holds the whole dataset and the same window RNG (seeded
  from the run seed, as a single process seeds it). Each step, every rank draws the same
  ``batch_size`` window starts and gathers only its contiguous share of them
  (:meth:`Group.shard`), as ``torch.utils.data.DistributedSampler`` does with a shared
  permutation. The union of the shards is the single-process batch, so a P-process run is
  the single-process run up to the order of floating-point sums, and one RNG state in the
  checkpoint resumes every rank.
* **Gradients averaged by hand.** After ``backward`` each rank scales its gradients and
  loss terms by its share of the batch and one all-reduce sums them
  (:meth:`Group.average`): the gradient of the global batch's mean loss, the same on every
  rank, before clipping. PyTorch's ``DistributedDataParallel`` is not used: it prepares its
  reduction in the wrapped module's ``forward``, but flinn's loss calls ``phi``,
  ``phi_inverse``, ``rollout`` and the linear part, never ``forward``; its equal-weight
  mean is wrong for unequal shards; and the NaN guard needs every rank to agree on a bad
  step, which the same all-reduce carries. The models are small (tens of thousands of
  numbers), so one flat all-reduce per step is latency, and DDP's bucketing and overlap with
  backward would buy nothing.
* **Rank 0 decides and writes.** Identical gradients keep the weights, Adam and the
  scheduler identical on every rank. Validation is split across ranks and summed. Rank 0
  alone locks the run folder and writes it; its epoch time, its stop reason and the outcome
  of its writes are broadcast (:meth:`Group.from_main`), so every rank stops at the same
  epoch, and an error on rank 0 ends every rank with one line instead of a hang.
* **Ctrl-C on any rank stops them all at the same step.** While training, SIGINT only
  marks the rank (:meth:`Group.noting_interrupts`); the mark travels in the step's
  all-reduce and in the epoch's verdict, and every rank raises ``KeyboardInterrupt`` at the
  same point, so the run ends "interrupted" with its last epoch saved, as a single process
  does. Raised where it arrives, it would leave the ranks in different collectives.
"""

from __future__ import annotations

import atexit
import os
import signal
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any, TypeVar

import torch
import torch.distributed as dist

from ..errors import ConfigError, FlinnError
from ..runtime import resolve_device

__all__ = ["Group", "PeerFailed", "is_follower", "launched", "leading", "session"]

T = TypeVar("T")

#: The loss terms that are means over the batch (or do not depend on it): averaged with the
#: gradients. ``max_abs_v`` is a maximum and is reduced as one.
_MEAN_TERMS = ("total", "l1", "l2", "l3", "l4", "l5", "controllability")


class PeerFailed(FlinnError):
    """Rank 0 stopped on an error (its message says which); the other ranks stop too."""


def launched() -> tuple[int, int, int] | None:
    """``(rank, world_size, local_rank)`` when started by torchrun, else None.

    torchrun sets ``RANK`` and ``WORLD_SIZE`` (and ``LOCAL_RANK``, the process's index on
    its machine, which defaults to ``RANK`` here); without both, this is a single process.

    Raises:
        ConfigError: the variables are set but are not a valid rank and world size.
    """
    if "RANK" not in os.environ or "WORLD_SIZE" not in os.environ:
        return None
    names = ("RANK", "WORLD_SIZE", "LOCAL_RANK")
    text = [os.environ.get(name, os.environ["RANK"]).strip() for name in names]
    if not all(t.isdecimal() for t in text):
        shown = ", ".join(f"{n}={t!r}" for n, t in zip(names, text, strict=True))
        raise ConfigError(f"torchrun's environment is not a valid rank and world size: {shown}")
    rank, world, local = (int(t) for t in text)
    if not 0 <= rank < world:
        raise ConfigError(f"RANK must be in [0, WORLD_SIZE), got RANK={rank}, WORLD_SIZE={world}")
    return rank, world, local


def is_follower() -> bool:
    """True in a torchrun process other than rank 0 (one that writes and prints nothing)."""
    ranks = launched()
    return ranks is not None and ranks[0] != 0


@dataclass(frozen=True)
class Group:
    """This process's place in the process group, and the collectives flinn uses.

    Every collective must be called by every rank in the same order; the trainer calls
    them at the same points of the same loop on all ranks.

    Attributes:
        rank: 0 .. world_size - 1; rank 0 writes the run folder.
        world_size: the number of processes.
        device: where this rank trains (``cuda:LOCAL_RANK`` under NCCL, else the CPU).
    """

    rank: int
    world_size: int
    device: torch.device
    _interrupted: list[bool] = field(default_factory=lambda: [False], repr=False, compare=False)

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    def shard(self, size: int) -> tuple[int, int]:
        """This rank's contiguous part ``[lo, hi)`` of ``size`` items (sizes differ by <= 1)."""
        return self.rank * size // self.world_size, (self.rank + 1) * size // self.world_size

    def broadcast(self, value: Any) -> Any:
        """Rank 0's ``value`` (any picklable object) on every rank."""
        box = [value]
        dist.broadcast_object_list(box, src=0)
        return box[0]

    def sum(self, value: float) -> float:
        """The sum over ranks of a float (in float64)."""
        total = torch.tensor([value], dtype=torch.float64, device=self.device)
        dist.all_reduce(total)
        return float(total.item())

    def from_main(self, action: Callable[[], T]) -> T:
        """Run ``action`` on rank 0 only and give every rank its result; when it raises,
        rank 0 raises that error and the others :class:`PeerFailed`."""
        if not self.is_main:
            return self.follow()
        with leading(self) as release:
            value = action()
            release(value)
        return value

    def follow(self) -> Any:
        """On a rank other than 0: what rank 0 releases in :func:`leading` (or its error)."""
        ok, value = self.broadcast(None)
        if not ok:
            raise PeerFailed(f"rank 0 stopped: {value}")
        return value

    @contextmanager
    def noting_interrupts(self) -> Iterator[None]:
        """For the block, Ctrl-C (SIGINT) marks this rank instead of raising; the mark is
        acted on by every rank together in :meth:`average` and :meth:`verdict`."""
        if threading.current_thread() is not threading.main_thread():
            yield
            return

        def note(signum: int, frame: Any) -> None:
            self._interrupted[0] = True

        previous = signal.signal(signal.SIGINT, note)
        try:
            yield
        finally:
            signal.signal(signal.SIGINT, previous if previous is not None else signal.SIG_DFL)

    def verdict(self, stopped: str | None) -> str | None:
        """Rank 0's ``stopped`` on every rank; KeyboardInterrupt on every rank when any
        was interrupted (see :meth:`noting_interrupts`)."""
        votes: list[Any] = [None] * self.world_size
        dist.all_gather_object(votes, (stopped, self._interrupted[0]))
        if any(interrupted for _, interrupted in votes):
            raise KeyboardInterrupt
        return votes[0][0]

    def agree(self, what: str, value: str) -> None:
        """Raise the same error on every rank unless every rank holds the same ``value``
        (a fingerprint of something all ranks must share)."""
        values: list[Any] = [None] * self.world_size
        dist.all_gather_object(values, value)
        differ = [r for r, v in enumerate(values) if v != values[0]]
        if differ:
            raise ConfigError(
                f"the ranks do not share the same {what}: rank(s) {differ} differ from rank "
                "0 (give every process the same files and options)"
            )

    def average(
        self, params: list[torch.nn.Parameter], terms: Any, share: float
    ) -> dict[str, float] | None:
        """Make every ``p.grad`` the share-weighted sum over ranks of the ranks' gradients
        (the global batch's mean-loss gradient) and return the loss terms reduced the same
        way (``max_abs_v``: the maximum); None on every rank when any rank's loss was not
        finite (its gradients were not computed, and the step must be undone).
        KeyboardInterrupt on every rank when any was interrupted (:meth:`noting_interrupts`).

        Args:
            params: the optimizer's parameters (one dtype and device), gradients after
                ``backward`` (None where a parameter got none, or the loss was not finite).
            terms: this rank's :class:`~flinn.losses.LossTerms`.
            share: this rank's part of the global batch, ``shard size / batch_size``.
        """
        ref = params[0]
        finite = bool(torch.isfinite(terms.total))
        pieces = [
            (p.grad if p.grad is not None and finite else torch.zeros_like(p)).reshape(-1)
            for p in params
        ]
        values = torch.stack([getattr(terms, k).detach().to(ref) for k in _MEAN_TERMS])
        if not finite:
            values = torch.zeros_like(values)  # the flag below discards the step
        flags = torch.tensor(
            [float(self._interrupted[0]), 0.0 if finite else 1.0],
            dtype=ref.dtype,
            device=ref.device,
        )
        buffer = torch.cat([torch.cat([*pieces, values]) * share, flags])
        dist.all_reduce(buffer)
        peak = terms.max_abs_v.detach().to(ref).reshape(1)
        dist.all_reduce(peak, op=dist.ReduceOp.MAX)
        interrupted, bad = buffer[-2:].tolist()
        if interrupted > 0:
            raise KeyboardInterrupt
        if bad > 0:
            return None
        offset = 0
        for p in params:
            size = p.numel()
            if p.grad is not None:
                p.grad = buffer[offset : offset + size].view_as(p)
            offset += size
        averaged = dict(zip(_MEAN_TERMS, buffer[offset:-2].tolist(), strict=True))
        return {**averaged, "max_abs_v": float(peak)}


@contextmanager
def leading(group: Group | None) -> Iterator[Callable[[Any], None]]:
    """On rank 0 (or a single process), a block that releases the other ranks waiting in
    :meth:`Group.follow` once, with ``release(payload)``; an error before that reaches them
    instead. For a single process, ``release`` does nothing."""
    if group is None:
        yield lambda payload: None
        return
    sent = False

    def release(payload: Any) -> None:
        nonlocal sent
        if not sent:
            sent = True
            group.broadcast((True, payload))

    try:
        yield release
    except BaseException as exc:
        if not sent:
            group.broadcast((False, _one_line(exc)))
        raise
    if not sent:
        group.broadcast((False, "rank 0 ended before the other ranks could start"))


@contextmanager
def session(device: str | torch.device = "auto") -> Iterator[Group | None]:
    """This process's :class:`Group` for the block when started by torchrun (None otherwise).

    The first session joins the process group; the backend follows the device: NCCL for
    CUDA, where ``"auto"`` and ``"cuda"`` mean ``cuda:LOCAL_RANK``, gloo for the CPU. The
    group then stays open until the process exits, and later sessions (the trainer's inside
    :func:`~flinn.training.start_run`'s, a second run in the same process) use it: joining
    the default group a second time after destroying it hung or failed on torchrun's
    agent-side store here (torch 2.x, gloo), so flinn joins once per process.

    Raises:
        ConfigError: a device other than this rank's, a backend torch lacks here, an open
            group that does not match torchrun's environment or the device.
    """
    ranks = launched()
    if ranks is None:
        yield None
        return
    rank, world, local = ranks
    dev = _rank_device(device, local)
    backend = "nccl" if dev.type == "cuda" else "gloo"
    if dist.is_initialized():
        if dist.get_rank() != rank or dist.get_world_size() != world:
            raise ConfigError("the open process group does not match RANK and WORLD_SIZE")
        if backend not in str(dist.get_backend()):
            raise ConfigError(
                f"the open process group uses {dist.get_backend()}, but training on {dev} "
                f"needs {backend}: train every run of one process on the same device"
            )
    else:
        _join(backend, rank, world, dev)
    yield Group(rank, world, dev)


def _join(backend: str, rank: int, world: int, device: torch.device) -> None:
    """Join torchrun's process group for the rest of the process."""
    available = dist.is_nccl_available() if backend == "nccl" else dist.is_gloo_available()
    if not available:
        raise ConfigError(f"this torch has no {backend} backend for distributed training")
    if device.type == "cuda":
        torch.cuda.set_device(device)
    try:
        dist.init_process_group(backend, init_method="env://", rank=rank, world_size=world)
    except (ValueError, KeyError) as exc:  # MASTER_ADDR or MASTER_PORT missing or bad
        raise ConfigError(f"cannot join torchrun's process group: {_one_line(exc)}") from None
    atexit.register(_leave)


def _leave() -> None:
    if dist.is_initialized():
        dist.destroy_process_group()


def _rank_device(device: str | torch.device, local_rank: int) -> torch.device:
    """This rank's device: CUDA ones become ``cuda:LOCAL_RANK`` (one GPU per process)."""
    name = str(device)
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cpu":
        return torch.device("cpu")
    own = f"cuda:{local_rank}"
    if name not in ("cuda", own):
        raise ConfigError(
            f"under torchrun each process trains on cuda:LOCAL_RANK ({own} here): give "
            f"--device cuda or auto, not {name!r}"
        )
    return resolve_device(own)


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text or type(exc).__name__
