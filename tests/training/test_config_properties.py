"""Property tests of the config loader: any TOML text or dict either gives a config that
round-trips through save_config/load_config, or a one-line FlinnError; nothing else."""

from __future__ import annotations

import dataclasses
import tempfile
from pathlib import Path
from typing import Any

from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from flinn.errors import FlinnError
from flinn.training import TrainConfig, load_config, save_config
from flinn.training.toml_format import dumps

SETTINGS = settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])

# -- values: anything TOML can hold (what a hand-edited file may contain) ----------------

WORDS = ["joint", "two-stage", "float32", "float64", "alpha-beta", "gamma-beta", "true", "1"]
scalars = st.one_of(
    st.booleans(),
    st.integers(-5, 300),
    st.integers(-(2**63), 2**63 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-2.0, 2.0),
    st.text(max_size=8),
    st.sampled_from(WORDS),
)
anything = st.one_of(scalars, st.lists(scalars, max_size=4))

# -- mostly valid values per field, so that many examples load ----------------------------

small_ints = st.integers(1, 500)
fraction = st.floats(0.0, 1.0)
positive = st.floats(0.0, 10.0)
VALID: dict[str, st.SearchStrategy[Any]] = {
    "epochs": small_ints,
    "steps_per_epoch": small_ints,
    "batch_size": small_ints,
    "window": small_ints,
    "curriculum": st.lists(st.integers(0, 200), max_size=4),
    "curriculum_epochs": small_ints,
    "learning_rate": positive,
    "plateau_factor": fraction,
    "plateau_patience": st.integers(-1, 50),
    "min_learning_rate": positive,
    "early_stop_patience": st.integers(-1, 100),
    "validation_fraction": fraction,
    "validation_horizon": positive,
    "max_minutes": positive,
    "seed": st.integers(-1, 2**63),
    "strategy": st.sampled_from(["joint", "two-stage", "magic"]),
    "stage1_fraction": fraction,
    "grad_clip": positive,
    "state_weights": st.lists(st.floats(-1.0, 5.0), max_size=4),
    "normalize_loss": st.booleans(),
    "eps2": positive,
    "eps3": positive,
}
LOSS = {f"a{i}": st.floats(-0.5, 5.0) for i in range(1, 5)}
MODEL: dict[str, st.SearchStrategy[Any]] = {
    "alpha_hidden": st.lists(st.integers(0, 64), max_size=3),
    "beta_hidden": st.lists(st.integers(0, 64), max_size=3),
    "coupling_hidden": st.lists(st.integers(0, 64), max_size=3),
    "blocks": st.integers(0, 4),
    "s_bound": positive,
    "eps1": positive,
    "rate_scale": positive,
    "dtype": st.sampled_from(["float32", "float64", "float16"]),
    "input_form": st.sampled_from(["alpha-beta", "gamma-beta", "beta"]),
}


def _table(fields: dict[str, st.SearchStrategy[Any]], extra: list[str]) -> st.SearchStrategy:
    """A dict over a random subset of ``fields`` (plus maybe unknown keys), each value
    valid-ish or anything at all."""
    names = sorted(fields) + extra
    pick = st.lists(st.sampled_from(names), unique=True, max_size=len(names))

    @st.composite
    def build(draw: st.DrawFn) -> dict[str, Any]:
        table = {}
        for name in draw(pick):
            good = fields.get(name)
            table[name] = draw(good if good is not None and draw(st.booleans()) else anything)
        return table

    return build()


@st.composite
def config_dicts(draw: st.DrawFn) -> dict[str, Any]:
    data = draw(_table(VALID, ["epochz", "loss_weights"]))
    if draw(st.booleans()):
        data["loss"] = draw(st.one_of(_table(LOSS, ["a5"]), anything))
    if draw(st.booleans()):
        data["model"] = draw(st.one_of(_table(MODEL, ["width"]), anything))
    return data


def _loads_or_one_line_error(path: Path) -> TrainConfig | None:
    try:
        config = load_config(path)
    except FlinnError as exc:
        message = str(exc)
        assert message and "\n" not in message, message
        event(f"refused: {type(exc).__name__}")
        return None
    event("loaded")
    return config


INTS = ("epochs", "steps_per_epoch", "batch_size", "window", "curriculum_epochs")
INTS += ("plateau_patience", "early_stop_patience", "seed")
FLOATS = ("learning_rate", "plateau_factor", "min_learning_rate", "validation_fraction")
FLOATS += ("stage1_fraction", "grad_clip", "eps2")
OPTIONAL_FLOATS = ("validation_horizon", "max_minutes", "eps3")


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_real(value: Any) -> bool:
    return _is_int(value) or (isinstance(value, float) and value == value)


def _well_typed(config: TrainConfig) -> None:
    """What loaded is what the trainer expects: no bool for an int, no str for a bool..."""
    assert all(_is_int(getattr(config, k)) and getattr(config, k) >= 0 for k in INTS)
    assert all(_is_real(getattr(config, k)) and getattr(config, k) > 0 for k in FLOATS)
    assert all(getattr(config, k) is None or _is_real(getattr(config, k)) for k in OPTIONAL_FLOATS)
    assert isinstance(config.curriculum, tuple)
    assert all(_is_int(w) and w >= 1 for w in config.curriculum)
    assert isinstance(config.normalize_loss, bool) and isinstance(config.strategy, str)
    weights = config.state_weights
    assert weights is None or (isinstance(weights, tuple) and min(weights) >= 0 < max(weights))
    assert all(_is_real(getattr(config.loss, f"a{i}")) for i in range(1, 5))
    model = config.model
    assert _is_int(model.blocks) and isinstance(model.dtype, str)
    for name in ("alpha_hidden", "beta_hidden", "coupling_hidden"):
        assert isinstance(getattr(model, name), tuple)
        assert all(_is_int(w) and w >= 1 for w in getattr(model, name))


def _round_trips(config: TrainConfig, folder: Path) -> None:
    _well_typed(config)
    save_config(config, folder / "again.toml")
    again = load_config(folder / "again.toml")
    assert again == config
    assert dataclasses.asdict(again) == dataclasses.asdict(config)


@SETTINGS
@given(config_dicts())
def test_generated_config_files_load_and_round_trip_or_fail_cleanly(data: dict) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        (folder / "c.toml").write_text(dumps(data), encoding="utf-8")
        config = _loads_or_one_line_error(folder / "c.toml")
        if config is not None:
            _round_trips(config, folder)


FRAGMENTS = [
    "epochs = 3",
    "epochs = 3.0",
    "seed = 7",
    'seed = "7"',
    "curriculum = [1, 2.5]",
    "normalize_loss = true",
    'normalize_loss = "true"',
    "state_weights = [1.0, -1.0]",
    "[model]",
    "[loss]",
    "[model.inner]",
    "[[model]]",
    "blocks = 2",
    "a1 = 1",
    "alpha_hidden = [8, 8]",
    "x = 1979-05-27T07:32:00Z",
    "x = {a = 1}",
    "epochs = ",
    "= 3",
    '"epochs" = 4',
    "epochs = [[[[1]]]]",
]


@SETTINGS
@given(
    st.one_of(
        st.lists(st.sampled_from(FRAGMENTS), max_size=8).map("\n".join),
        st.text(max_size=60),
        st.binary(max_size=60).map(lambda b: b.decode("latin-1")),
    )
)
def test_arbitrary_text_loads_or_fails_cleanly(text: str) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        (folder / "c.toml").write_bytes(text.encode("utf-8", "surrogatepass"))
        config = _loads_or_one_line_error(folder / "c.toml")
        if config is not None:
            _round_trips(config, folder)


python_values = st.one_of(
    anything,
    st.none(),
    st.tuples(st.integers(1, 9), st.integers(1, 9)),
    st.dictionaries(st.sampled_from(["a1", "blocks", "x"]), scalars, max_size=2),
    st.just(object()),
    st.binary(max_size=3),
)


@SETTINGS
@given(st.dictionaries(st.sampled_from([*VALID, "loss", "model", "nope"]), python_values))
def test_from_dict_gives_a_config_or_a_flinn_error(data: dict) -> None:
    try:
        config = TrainConfig.from_dict(data)
    except FlinnError as exc:
        assert "\n" not in str(exc)
        return
    _well_typed(config)
    assert TrainConfig.from_dict(config.to_dict()) == config


pos = st.floats(1e-12, 1e12)
open_unit = st.floats(0.0, 1.0, exclude_min=True, exclude_max=True)
widths = st.lists(st.integers(1, 4096), max_size=3)
valid_models = st.fixed_dictionaries(
    {},
    optional={
        "alpha_hidden": widths,
        "beta_hidden": widths,
        "coupling_hidden": widths,
        "blocks": st.integers(1, 8),
        "s_bound": pos,
        "eps1": pos,
        "rate_scale": st.none() | pos,
        "dtype": st.sampled_from(["float32", "float64"]),
        "input_form": st.sampled_from(["alpha-beta", "gamma-beta"]),
    },
)
valid_configs = st.fixed_dictionaries(
    {},
    optional={
        "epochs": st.integers(1, 2**63 - 1),
        "window": st.integers(1, 10**6),
        "curriculum": st.lists(st.integers(1, 10**6), max_size=5),
        "learning_rate": pos,
        "plateau_factor": open_unit,
        "plateau_patience": st.integers(1, 10**6),
        "early_stop_patience": st.integers(1, 10**6),
        "validation_fraction": open_unit,
        "validation_horizon": st.none() | pos,
        "max_minutes": st.none() | pos,
        "seed": st.integers(0, 2**63 - 1),
        "strategy": st.sampled_from(["joint", "two-stage"]),
        "state_weights": st.none()
        | st.lists(st.floats(0.0, 1e6), min_size=1, max_size=5).filter(any),
        "normalize_loss": st.booleans(),
        "eps3": st.none() | pos,
        "loss": st.fixed_dictionaries(
            {}, optional={f"a{i}": st.floats(0, 1e6) for i in range(1, 5)}
        ),
        "model": valid_models,
    },
)


@SETTINGS
@given(valid_configs)
def test_valid_configs_round_trip_exactly(data: dict) -> None:
    config = TrainConfig.from_dict(data)
    with tempfile.TemporaryDirectory() as tmp:
        _round_trips(config, Path(tmp))
