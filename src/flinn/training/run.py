"""A training run as ``flinn train`` starts and resumes it: data, run folder, provenance.

:func:`start_run` loads the user's data (or simulates the system's default set), simulates
the zero-input set a two-stage run needs, checks it all before creating the run folder, then
records where the data came from (``source.json``) and trains. :func:`resume_run` reads that
record back and continues.

Under torchrun rank 0 does all of that; the other ranks wait until it has written the run
folder's inputs, then read them back as a resume does (so they train on exactly its data).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from ..data import Dataset
from ..dataset_files import dataset_suffix
from ..errors import ArgumentError, ConfigError, DataError, RunFolderError
from ..models import FLNet
from ..systems import ControlAffineSystem, get_system
from . import distributed
from .checkpoint import load_checkpoint
from .config import TrainConfig, load_config, save_config
from .initial_model import InitialModel, initial_model
from .lock import LOCK_NAME
from .outputs import choose_outputs
from .prior import SINDYC, PriorFit, fitted_prior, with_prior
from .problem import check_training_data, dataset_fingerprint, paper_state_weights
from .recipes import default_training_set
from .run_folder import RunFolder, new_run_path
from .trainer import TrainingResult, train
from .zero_input import simulate_zero_input

__all__ = ["resume_run", "start_run"]

# The zero-input set's seed is the training seed shifted by this (any fixed offset would do:
# it only has to differ from the training set's seed, and stay put so runs reproduce).
_ZERO_INPUT_SEED_OFFSET = 7919

Say = Callable[[str], None]
DataFiles = str | Path | Sequence[str | Path]


def start_run(
    config: TrainConfig,
    out: str | Path | None = None,
    *,
    data: DataFiles | None = None,
    system: str | ControlAffineSystem | None = None,
    device: str = "auto",
    progress: bool = True,
    log: Say | None = None,
    init: str | Path | None = None,
    control_plant: str | None = None,
    prior_fit: PriorFit | None = None,
) -> TrainingResult:
    """Train a new run into the folder ``out`` (default: a new dated folder under runs/).

    Args:
        config: the training configuration.
        out: a new or empty folder; anything else is refused (RunFolderError).
        data: one or more ``.npz`` / ``.csv`` files of logged trajectories (several are
            trained on together). Without it, the default set of ``system`` is simulated
            with ``config.seed`` and saved in the run folder as ``data.npz``: the paper's
            set, or the sizes of :func:`~flinn.training.recipes.default_training_set`, with
            the paper's set beside it as ``control-data.npz`` for the control model.
        system: a built-in system name or a system: without ``data``, what to simulate;
            with it, the system the data came from (default: the one the data names), for
            the paper's L1 weights and the zero-input data of two-stage training.
        device, progress: as for :func:`~flinn.training.train`.
        log: where progress messages go (default: stderr).
        init: a trained run folder (its best checkpoint) or a checkpoint file to fine-tune.
            The run trains on that run's own training data (when its folder says where
            they are) plus ``data``, from the initial model's weights, normalisers and
            architecture; the combined data and a copy of the checkpoint are saved in the
            run folder, so it resumes without them.
        control_plant: the ``--plant`` spec that ``flinn train`` trains the run's control
            model on after this training (recorded in ``source.json``, so a resumed run
            trains it too; :mod:`flinn.cli.train_control`).
        prior_fit: how ``config.model.prior = "sindyc"`` is fitted to the training split
            (:data:`~flinn.training.prior.PriorFit`; the CLI gives SINDYc's); the fitted
            prior is saved in the run folder as ``prior.py``.
    """
    with distributed.session(device) as group:
        if group is not None and not group.is_main:
            root, config = group.follow()  # once rank 0 has written the run's inputs
            return _train_recorded(RunFolder(Path(root)), None, config, device)
        with distributed.leading(group) as ready:
            return _start_run(
                config,
                out,
                data,
                system,
                device,
                progress,
                log,
                init,
                ready,
                control_plant,
                prior_fit,
            )


def _start_run(
    config: TrainConfig,
    out: str | Path | None,
    data: DataFiles | None,
    system: str | ControlAffineSystem | None,
    device: str,
    progress: bool,
    log: Say | None,
    init: str | Path | None,
    ready: Callable[[tuple[str, TrainConfig]], None],
    control_plant: str | None = None,
    prior_fit: PriorFit | None = None,
) -> TrainingResult:
    """:func:`start_run`'s work; ``ready`` releases torchrun's other ranks before training."""
    say = log or _stderr
    if config.model.prior == SINDYC and (prior_fit is None or init is not None):
        raise ConfigError(
            "--prior sindyc starts a new model from a fit to its training data: it cannot "
            "fine-tune (--init keeps its model's own prior)"
            if init is not None
            else "--prior sindyc needs a fit of the training data (flinn train gives SINDYc's)"
        )
    files = _readable_files(data, system is not None or init is not None)
    chosen = named_system(system) if system is not None else None
    if chosen is not None or config.model.prior not in (None, "nominal"):
        config = with_prior(config, chosen.name if chosen is not None else None)  # early
    start = None if init is None else initial_model(init)
    initial_checkpoint = None if start is None else load_checkpoint(start.checkpoint)
    initial = None if initial_checkpoint is None else initial_checkpoint.model
    name = chosen.name if chosen is not None else "data"
    folder = RunFolder(Path(out) if out is not None else new_run_path("runs", f"train-{name}"))
    restarting = folder.stopped_before_first_epoch()
    folder.check_new(allow_inputs=False)  # before minutes of simulation
    say(f"run folder: {folder.root}")
    if restarting:
        say(f"note: {folder.root} holds a run stopped before its first epoch: starting it again")
    if start is not None and initial_checkpoint is not None:
        say(start.describe(init))
        _note_other_a5(start, config, say)
        dataset, source = _fine_tuning_data(
            Path(init), start, files, chosen, config, progress, say, initial_checkpoint.info
        )
    else:
        dataset, source = _new_training_data(files, chosen, folder, config.seed, progress, say)
    if chosen is None and dataset.system:
        chosen = known_system(dataset.system)
    if chosen is not None:
        source["system"] = chosen.name
    if control_plant is not None:
        source["control_plant"] = control_plant
    zero_input = _zero_input_data(config, chosen, dataset, progress)
    train_split, _ = check_training_data(dataset, config, zero_input)
    config = with_prior(config, chosen.name if chosen is not None else dataset.system or None)
    recorded = (initial.config if initial is not None else config.model).outputs
    outputs = choose_outputs(
        dataset,
        config.outputs,
        recorded,
        infer=initial is None,
        system=chosen.name if chosen is not None else None,
    )
    if outputs is not None:
        source["outputs"] = outputs.to_json(dataset.state_names)
        lent = outputs.how.startswith("system") and not dataset.system
        if lent or dataset.m == 1:
            # Logs that do not name the system given with them (a CSV), and one input's
            # inferred output: training reads only the data and infers no single output,
            # so it gets them as the config's.
            config = config.replace(outputs=outputs.outputs)
    prior_text = None
    if config.model.prior == SINDYC:
        say(f"fitting the prior to {train_split.num_trajectories} training trajectories ...")
        config, prior_text = fitted_prior(
            config, train_split, folder.prior, prior_fit, outputs.outputs if outputs else None
        )
    created, held = not folder.root.exists(), False
    try:
        with folder.hold(new=True, allow_inputs=False):
            held = True
            if source["data"] == folder.data.name:
                folder.write(folder.data, dataset.save)
            if source.get("control_data") == folder.control_data.name:
                folder.write(folder.control_data, _paper_data(chosen, config.seed, say).save)
            if start is not None:
                folder.write(folder.init, lambda path: shutil.copyfile(start.checkpoint, path))
            if zero_input is not None:
                folder.write(folder.zero_input, zero_input.save)
            if prior_text is not None:
                folder.write(folder.prior, lambda path: path.write_bytes(prior_text.encode()))
                say(f"prior: the fitted model of the training split, in {folder.prior}")
            # The configuration goes with the source, so that a run killed before its first
            # epoch can still be started again by --resume.
            folder.write(folder.config, lambda path: save_config(config, path))
            folder.write_json(folder.source, source)
            say(dataset.summary())
            if outputs is not None:
                say(outputs.describe(dataset.state_names))
            ready((str(folder.root), config))
            return _train_in(
                folder, dataset, config, chosen, zero_input, initial, device, progress, log
            )
    except BaseException:
        if created and held and not folder.metrics.exists():
            _discard(folder)  # refused before training began (a bad device, say): leave nothing
        raise


def _readable_files(data: DataFiles | None, simulate_or_init: bool) -> list[str | Path]:
    """The data files given, each refused (before anything is said) where flinn cannot read
    it, or named twice; none only with a system to simulate or a run to fine-tune."""
    files = _data_files(data)
    if not files and not simulate_or_init:
        raise ArgumentError("give data (a file of logged trajectories) or a system to simulate")
    _refuse_repeated_files(files)
    for f in files:
        dataset_suffix(f)
        if not Path(f).is_file():
            raise DataError(f"{f}: cannot read: no such file")
    return files


def _zero_input_data(
    config: TrainConfig, chosen: ControlAffineSystem | None, dataset: Dataset, progress: bool
) -> Dataset | None:
    """Two-stage training's zero-input trajectories of ``chosen``, shaped like ``dataset``
    (none for joint training)."""
    if config.strategy != "two-stage":
        return None
    if chosen is None:
        raise ConfigError("two-stage training simulates zero-input data: give --system")
    return simulate_zero_input(
        chosen, like=dataset, seed=config.seed + _ZERO_INPUT_SEED_OFFSET, progress=progress
    )


def _default_data(system: ControlAffineSystem, seed: int, progress: bool, say: Say) -> Dataset:
    """The training set ``flinn train --system NAME`` simulates: the paper's, or the sizes of
    :func:`~flinn.training.recipes.default_training_set`."""
    from ..generation import simulate_dataset

    sizes = default_training_set(system.name)
    what = (
        f"{sizes['trajectories']:g} runs of {sizes['duration']:g} s"
        if sizes
        else "the paper's training set"
    )
    say(f"simulating {what} for {system.name} ...")
    return simulate_dataset(system, seed=seed, progress=progress, **sizes)


def _paper_data(system: ControlAffineSystem, seed: int, say: Say) -> Dataset:
    """The paper's training set of ``system``: its control model's data, where the default
    set (the predictor's) is another. The closed loop needs the paper's long runs that
    settle: on C1 a control model trained on the 300 short runs settled at 1.79-2.67x the
    exact law's median time against 1.18-1.35x (docs/default_model.md)."""
    from ..generation import simulate_dataset

    say(f"simulating the paper's training set for {system.name}'s control model ...")
    return simulate_dataset(system, seed=seed)


def _new_training_data(
    files: list[str | Path],
    chosen: ControlAffineSystem | None,
    folder: RunFolder,
    seed: int,
    progress: bool,
    say: Say,
) -> tuple[Dataset, dict]:
    """A new run's data and its ``source.json`` entry: the files given (checked against the
    system given with them), else the default set of ``chosen``, simulated."""
    if not files:
        source: dict = {"data": folder.data.name}  # relative: the folder can move
        if default_training_set(chosen.name):  # not the paper's: the control model's is
            source["control_data"] = folder.control_data.name
        return _default_data(chosen, seed, progress, say), source
    dataset = _load_all(files)
    source = {"data": str(Path(files[0]).resolve())}
    if len(files) > 1:
        source = {"data": folder.data.name, "sources": [str(Path(f).resolve()) for f in files]}
    if chosen is not None:
        _check_data_system(dataset, chosen)
    return dataset, source


def resume_run(
    run: str | Path,
    *,
    data: str | Path | None = None,
    device: str = "auto",
    progress: bool = True,
    log: Say | None = None,
) -> TrainingResult:
    """Continue the interrupted run in folder ``run`` on the data its ``source.json`` names
    (or ``data``, if that file moved); the result is as if it had never stopped."""
    folder = RunFolder(Path(run))
    # Killed before its first epoch: nothing to continue, so the run starts again (every
    # rank decides from the files as they are before rank 0 writes anything).
    config = _restart_config(folder)
    if config is None and not folder.last.is_file():
        raise RunFolderError(f"cannot resume: {run} holds no last.safetensors checkpoint")
    with distributed.session(device) as group:
        if group is not None and not group.is_main:
            group.follow()  # rank 0 holds the folder and has read its inputs
            return _train_recorded(folder, data, config, device)
        with distributed.leading(group) as ready, folder.hold(new=False):
            if config is not None:
                (log or _stderr)(
                    f"note: {run} was stopped before its first epoch: starting it again"
                )
            return _train_recorded(folder, data, config, device, progress, log, ready)


def _restart_config(folder: RunFolder) -> TrainConfig | None:
    """The configuration to start ``folder``'s run again with, when it was stopped before
    its first epoch (None: it has a checkpoint to resume, or is not a run)."""
    if folder.last.is_file() or not folder.stopped_before_first_epoch():
        return None
    if not folder.config.is_file():
        raise RunFolderError(
            f"cannot resume: {folder.root} was stopped before its first epoch and saved no "
            "config.toml: run the command that started it again"
        )
    return load_config(folder.config)


def _train_recorded(
    folder: RunFolder,
    data: str | Path | None,
    config: TrainConfig | None,
    device: str,
    progress: bool = False,
    log: Say | None = None,
    ready: Callable[[None], None] | None = None,
) -> TrainingResult:
    """Train on the inputs the run folder records: resume its run when ``config`` is None,
    else start it (a torchrun rank other than 0, once rank 0 has written them)."""
    source = folder.read_source()
    system = known_system(source["system"], strict=True) if source.get("system") else None
    data_path = data if data is not None else source.get("data")
    if not data_path:
        raise RunFolderError(f"{folder.source} does not say which data it trained on: give --data")
    data_file = Path(data_path)
    # Data that flinn simulated lives in the run folder and is recorded relative to it.
    if data is None and not data_file.is_absolute():
        data_file = folder.root / data_file
    dataset = Dataset.load(data_file)
    zero = Dataset.load(folder.zero_input) if folder.zero_input.is_file() else None
    initial = load_checkpoint(folder.init).model if source.get("init") else None
    if ready is not None:
        ready(None)
    return _train_in(folder, dataset, config, system, zero, initial, device, progress, log)


def _train_in(
    folder: RunFolder,
    dataset: Dataset,
    config: TrainConfig | None,
    system: ControlAffineSystem | None,
    zero_input: Dataset | None,
    init: FLNet | None,
    device: str,
    progress: bool,
    log: Say | None,
) -> TrainingResult:
    """:func:`train` in ``folder`` with the state weights of ``system``'s paper (when it is a
    built-in system); ``config`` None resumes the run the folder holds."""
    return train(
        dataset,
        config,
        folder.root,
        resume=config is None,
        zero_input=zero_input,
        default_state_weights=paper_state_weights(system),
        device=device,
        progress=progress,
        log=log,
        init=init,
    )


def _data_files(data: DataFiles | None) -> list[str | Path]:
    if data is None:
        return []
    if isinstance(data, (str, Path)):
        return [data]
    return list(data)


def _load_all(files: Sequence[str | Path]) -> Dataset:
    """The trajectories of every file, in order (one Dataset)."""
    dataset = Dataset.load(files[0])
    for more in files[1:]:
        dataset = dataset.concatenate(Dataset.load(more))
    return dataset


def _refuse_repeated_files(files: Sequence[str | Path]) -> None:
    """ArgumentError when one data file is given twice (by any spelling of its path): its
    trajectories would count twice and land in both the training and validation sets."""
    seen: dict[str, str | Path] = {}
    for f in files:
        key = os.path.realpath(f)
        if key in seen:
            raise ArgumentError(
                f"--data names {f} twice ({seen[key]} is the same file): each file may be "
                "given once"
            )
        seen[key] = f


def _fine_tuning_data(
    init: Path,
    start: InitialModel,
    files: list[str | Path],
    system: ControlAffineSystem | None,
    config: TrainConfig,
    progress: bool,
    say: Say,
    init_info: dict,
) -> tuple[Dataset, dict]:
    """A fine-tuning run's data: what the initial model ``start`` was trained on (when its
    folder says; else the paper's set of ``system`` when no files are given), then
    ``files``. Always saved in the new run folder (its ``source.json`` says what went in)."""
    parts, sources = [], []
    if start.data:
        parts.append(_own_data(init, start, init_info))
        sources.extend(str(f.resolve()) for f in start.data)
    elif files:
        say(f"note: {init} does not say where its training data are: training on --data only")
    else:
        if system is None:
            raise ArgumentError(
                f"{init} does not say which data it trained on: give --data or --system"
            )
        parts.append(_default_data(system, config.seed, progress, say))
        sources.append(f"simulated: {system.name} default set, seed {config.seed}")
    for f in files:
        parts.append(Dataset.load(f))
        sources.append(str(Path(f).resolve()))
    dataset = parts[0]
    for more in parts[1:]:
        dataset = dataset.concatenate(more)
    say(f"fine-tuning {init} on {len(parts)} part(s): {dataset.num_trajectories} trajectories")
    source = {
        "data": "data.npz",
        "sources": sources,
        "init": "init.safetensors",
        "init_from": str(start.checkpoint.resolve()),
        "init_model": start.role,
    }
    return dataset, source


def _note_other_a5(start: InitialModel, config: TrainConfig, say: Say) -> None:
    """Say so where ``config`` fine-tunes ``start`` with another one-step weight than its own."""
    own = None if start.config is None else load_config(start.config).loss.a5
    if own is not None and own != config.loss.a5:
        say(
            f"note: {start.checkpoint} was trained with a5 = {own:g}; this run uses "
            f"a5 = {config.loss.a5:g}"
        )


def _own_data(init: Path, start: InitialModel, init_info: dict) -> Dataset:
    """The data ``start`` was trained on, refused (DataError) where they changed since."""
    own = _load_all(start.data)
    recorded = init_info.get("data_fingerprint")
    if recorded is not None and recorded != dataset_fingerprint(own):
        names = " + ".join(str(f) for f in start.data)
        raise DataError(
            f"{names}, the data {init} was trained on, changed since: restore it, or "
            f"fine-tune {start.checkpoint} (the file) on --data alone"
        )
    return own


def _discard(folder: RunFolder) -> None:
    """Remove a run folder this run created, holding only what this run wrote into it."""
    for path in (
        folder.config,
        folder.source,
        folder.data,
        folder.zero_input,
        folder.init,
        folder.root / LOCK_NAME,
    ):
        path.unlink(missing_ok=True)
    with contextlib.suppress(OSError):  # not empty after all: leave it
        folder.root.rmdir()


def _check_data_system(dataset: Dataset, system: ControlAffineSystem) -> None:
    """Refuse logs that cannot have come from the ``system`` given with them."""
    if dataset.system and dataset.system != system.name:
        raise ArgumentError(
            f"the data were logged on system {dataset.system!r}, not {system.name!r}: "
            "give --system only for logs of that system (or leave it out)"
        )
    if dataset.n != system.n:
        raise ArgumentError(
            f"the data have {dataset.n} states but system {system.name!r} has {system.n}"
        )


def named_system(system: str | ControlAffineSystem) -> ControlAffineSystem:
    """The built-in system ``system`` names (ArgumentError for an unknown name), or
    ``system`` itself."""
    if isinstance(system, str):
        try:
            return get_system(system)
        except KeyError as exc:
            raise ArgumentError(exc.args[0] if exc.args else f"unknown system {system!r}") from None
    return system


def known_system(name: str | None, strict: bool = False) -> ControlAffineSystem | None:
    """The built-in system a dataset or run names; None (or, if ``strict``, an error) when
    flinn does not know it, and None for no name."""
    if not name:
        return None
    try:
        return get_system(name)
    except KeyError:
        if strict:
            raise RunFolderError(f"source.json names an unknown system {name!r}") from None
        return None


def _stderr(message: str) -> None:
    print(message, file=sys.stderr)
