"""Configuration: SPEC defaults, TOML round trip, overrides, validation errors, hash."""

from __future__ import annotations

import dataclasses
import tomllib

import pytest

from pkmpipe.config import (
    Config,
    CostConfig,
    LimitsConfig,
    MachineConfig,
    WorkspaceConfig,
    kind_config,
    load_config,
    parse_override,
)
from pkmpipe.exceptions import ConfigError, PkmpipeError

# --- defaults are SPEC's ------------------------------------------------------------------------


def test_machine_defaults_are_spec_values(config):
    m = config.machine
    assert (m.r, m.R, m.L) == (0.75, 1.2030, 1.9725)
    assert (m.m_ee, m.m_leg, m.m_s) == (200.0, 570.5, 70.0)
    assert m.g_y == 0.0
    assert (m.F_v, m.F_c, m.eps_f) == (150.0, 25.0, 0.005)
    assert m.C_v == m.C_d == m.C_dec == (0.0, 0.0)
    assert not m.has_contact


def test_workspace_and_limits_defaults_are_spec_values(config):
    w, lim = config.workspace, config.limits
    assert (w.x_min, w.x_max, w.y_min, w.y_max) == (-0.8, 0.8, -1.72, -0.72)
    assert (lim.h_min, lim.h_max) == (0.005, 0.7)
    assert lim.tau_min == (-550.0, -700.0)
    assert lim.tau_max == (550.0, 700.0)
    assert (lim.v_max, lim.a_max) == (0.2, 2.0)
    assert (lim.kappa_min, lim.kappa_max) == (1.0, 50.0)
    assert lim.T_max == 10.0
    assert lim.tol_pass == 1e-3


def test_problem_cost_solver_defaults_are_spec_values(config):
    assert (config.cost.w_e, config.cost.w_v, config.cost.w_t) == (1.0, 1.0, 1.0)
    assert config.cost.quadrature == "interval"
    assert config.problem.N == 20
    assert config.problem.integrator == "exact"
    assert config.problem.substeps == 8
    assert config.solver.omega_star == config.solver.eta_star == 1e-7
    assert 1.2 <= config.solver.mu_growth <= 10.0


def test_dataset_cluster_train_defaults_are_spec_values(config):
    assert config.dataset.n_trajectories == 200
    assert config.dataset.min_distance == 0.2
    assert (config.dataset.train_fraction, config.dataset.test_fraction) == (0.8, 0.1)
    c = config.cluster
    assert (c.radius, c.squash_factor, c.accept_ratio, c.reject_ratio) == (0.9, 0.5, 1.0, 0.7)
    assert config.train.inputs == "state"
    assert config.evaluate.perturbation == 0.05


def test_keys_that_scripts_use_exist(config):
    # SPEC §9: these dotted keys are an interface
    data = config.to_dict()
    for dotted in (
        "machine.m_ee",
        "limits.T_max",
        "cost.w_t",
        "dataset.n_trajectories",
        "dataset.seed",
        "train.inputs",
    ):
        section, key = dotted.split(".")
        assert key in data[section], dotted
    assert isinstance(config.dataset.seed, int)
    assert isinstance(config.dataset.n_trajectories, int)


def test_config_is_frozen(config):
    with pytest.raises(dataclasses.FrozenInstanceError):
        config.machine.m_ee = 1.0  # type: ignore[misc]


# --- TOML round trip ----------------------------------------------------------------------------


def _non_default() -> Config:
    return Config(
        machine=MachineConfig(
            m_ee=250.0, g_y=-9.81, C_v=(30.0, 40.0), C_d=(5.0, 5.0), C_dec=(0.01, 0.02)
        ),
        workspace=WorkspaceConfig.box(x=(-0.5, 0.6), y=(-1.6, -0.9)),
        limits=LimitsConfig(
            tau_min=(-15000.0, -16000.0),
            tau_max=(16000.0, 17000.0),
            T_max=8.5,
            h_min=0.01,
            kappa_max=5.0,
        ),
        cost=CostConfig(w_t=0.0, w_e=0.1 + 0.2, quadrature="left"),
    ).with_overrides(
        [
            "problem.N=30",
            "problem.integrator=abm4",
            "dataset.seed=7",
            "dataset.n_trajectories=12",
            "train.inputs=state+goal",
            "train.consequent=sugeno",
            "evaluate.table2_N=[5, 7]",
            "solver.mu_max=1e15",
        ]
    )


@pytest.mark.parametrize("cfg", [Config(), _non_default()], ids=["default", "non-default"])
def test_toml_round_trip(cfg):
    text = cfg.to_toml()
    back = Config.from_dict(tomllib.loads(text))
    assert back == cfg
    assert back.hash() == cfg.hash()
    assert back.to_toml() == text


def test_toml_is_complete(config):
    data = tomllib.loads(config.to_toml())
    for f in dataclasses.fields(Config):
        section = getattr(config, f.name)
        if f.name == "workspace":
            expected = {"x_min", "x_max", "y_min", "y_max"}
        else:
            expected = {g.name for g in dataclasses.fields(section) if g.init}
            expected -= set(LimitsConfig.ANGULAR_KEYS) if f.name == "limits" else set()
            expected |= {"kind"} if f.name == "machine" else set()
        assert set(data[f.name]) == expected


def test_non_default_round_trip_keeps_values():
    cfg = _non_default()
    back = Config.from_dict(tomllib.loads(cfg.to_toml()))
    assert back.cost.w_e == 0.1 + 0.2  # exact float, not a rounded print
    assert back.machine.C_dec == (0.01, 0.02)
    assert back.evaluate.table2_N == (5, 7)
    assert back.problem.N == 30
    assert back.train.inputs == "state+goal"


def test_partial_dict_keeps_other_defaults():
    cfg = Config.from_dict({"limits": {"T_max": 8}})
    assert cfg.limits.T_max == 8.0
    assert isinstance(cfg.limits.T_max, float)
    assert cfg.replace(limits=LimitsConfig()) == Config()


# --- overrides ----------------------------------------------------------------------------------


def test_with_overrides(config):
    cfg = config.with_overrides(
        [
            "machine.m_ee=250",
            "limits.T_max=8.5",
            "cost.w_t=0",
            "dataset.n_trajectories=10",
            "dataset.seed=99",
            "train.inputs=state+goal",
            "limits.tau_max=[600.0, 800.0]",
            'problem.integrator="rk4"',
        ]
    )
    assert cfg.machine.m_ee == 250.0
    assert cfg.limits.T_max == 8.5
    assert cfg.cost.w_t == 0.0
    assert cfg.dataset.n_trajectories == 10
    assert cfg.dataset.seed == 99
    assert cfg.train.inputs == "state+goal"
    assert cfg.limits.tau_max == (600.0, 800.0)
    assert cfg.problem.integrator == "rk4"
    # the rest is untouched, and the original is unchanged
    assert cfg.machine.L == config.machine.L
    assert config == Config()


def test_later_override_wins_and_no_override_is_identity(config):
    assert config.with_overrides(["limits.T_max=8", "limits.T_max=9"]).limits.T_max == 9.0
    assert config.with_overrides([]) == config


def test_parse_override():
    assert parse_override("limits.T_max=8") == ("limits", "T_max", 8)
    assert parse_override(" train.inputs = state+goal ") == ("train", "inputs", "state+goal")
    assert parse_override("limits.tau_max=[1.0, 2.0]") == ("limits", "tau_max", [1.0, 2.0])


@pytest.mark.parametrize("item", ["limits", "limits.T_max", "T_max=8", ".T_max=8", "limits.=8"])
def test_malformed_override_raises(config, item):
    with pytest.raises(ConfigError, match=r"expected section\.key=value"):
        config.with_overrides([item])


# --- bad inputs: ConfigError naming the field and the value -------------------------------------

BAD_OVERRIDES = [
    # (override, regex the message must match: field and value)
    ("machine.m_ee=nan", r"machine\.m_ee = nan"),
    ("limits.tau_max=[nan, 700.0]", r"limits\.tau_max\[0\] = nan"),
    ("machine.m_ee=-5", r"machine\.m_ee = -5(\.0)? .*> 0"),
    ("machine.L=-1.0", r"machine\.L = -1\.0"),
    ("machine.F_v=-1", r"machine\.F_v = -1(\.0)? .*>= 0"),
    ("limits.v_max=0", r"limits\.v_max = 0(\.0)?"),
    ("limits.T_max=inf", r"limits\.T_max = inf"),
    ("dataset.n_trajectories=0", r"dataset\.n_trajectories = 0"),
    ("dataset.seed=-1", r"dataset\.seed = -1"),
    ("limits.h_max=0.001", r"limits\.h_max = 0\.001 .*limits\.h_min = 0\.005"),
    ("workspace.x_max=-0.9", r"workspace\.x_max = -0\.9 .*workspace\.x_min = -0\.8"),
    ("workspace.y_min=-0.5", r"workspace\.y_max = -0\.72 .*workspace\.y_min = -0\.5"),
    ("limits.tau_min=[10.0, -700.0]", r"limits\.tau_min\[0\] = 10\.0"),
    ("limits.kappa_max=0.5", r"limits\.kappa_max = 0\.5"),
    ("foo.bar=1", r"unknown section 'foo'"),
    ("machine.mass=1", r"unknown key machine\.mass"),
    ('machine.m_ee="heavy"', r"machine\.m_ee = 'heavy'.*number"),
    ("machine.m_ee=heavy", r"machine\.m_ee = 'heavy'.*number"),
    ("machine.m_ee=true", r"machine\.m_ee = True.*number"),
    ("problem.N=20.5", r"problem\.N = 20\.5.*integer"),
    ('problem.N="20"', r"problem\.N = '20'.*integer"),
    ("problem.N=1", r"problem\.N = 1"),
    ("limits.tau_max=[550.0, 700.0, 1.0]", r"limits\.tau_max = \[550\.0, 700\.0, 1\.0\].*2 values"),
    ("limits.tau_max=[550.0]", r"limits\.tau_max = \[550\.0\].*2 values"),
    ("limits.tau_max=550.0", r"limits\.tau_max = 550\.0.*list"),
    ("machine.L=1.0", r"not reachable by machine\.kind = biglide with machine\.L = 1\.0"),
    ("machine.R=0.7", r"machine\.R = 0\.7 .*machine\.r = 0\.75"),
    ("cost.quadrature=simpson", r"cost\.quadrature = 'simpson'.*interval, left"),
    ("problem.integrator=euler", r"problem\.integrator = 'euler'.*exact"),
    ("train.inputs=goal", r"train\.inputs = 'goal'.*state\+goal"),
    ("train.consequent=mamdani", r"train\.consequent = 'mamdani'"),
    ("cost.w_t=-1", r"cost\.w_t = -1"),
    ("cluster.reject_ratio=1.5", r"cluster\.reject_ratio = 1\.5"),
    ("solver.mu_growth=20", r"solver\.mu_growth = 20(\.0)?"),
    ("solver.initial=trapezoid", r"solver\.initial = 'trapezoid'.*equal, cruise"),
    ("evaluate.table2_N=[1, 20]", r"evaluate\.table2_N = \[1, 20\]"),
    ("evaluate.table2_N=[10.5]", r"evaluate\.table2_N\[0\] = 10\.5"),
]


@pytest.mark.parametrize(("item", "pattern"), BAD_OVERRIDES, ids=[b[0] for b in BAD_OVERRIDES])
def test_bad_override_raises_config_error(config, item, pattern):
    with pytest.raises(ConfigError, match=pattern) as info:
        config.with_overrides([item])
    assert isinstance(info.value, ValueError)
    assert isinstance(info.value, PkmpipeError)


def _float_fields() -> list[tuple[str, str]]:
    return [
        (section, key)
        for section, values in Config().to_dict().items()
        for key, value in values.items()
        if isinstance(value, float)
    ]


@pytest.mark.parametrize(("section", "key"), _float_fields())
@pytest.mark.parametrize("value", ["inf", "-inf", "1" + "0" * 400])
def test_every_float_field_says_finite_for_infinite_values(config, section, key, value):
    """inf is refused as not finite, never as "must be > 0" (nor as a range it misses)."""
    with pytest.raises(
        ConfigError,
        match=rf"{section}\.{key}(\[0\])? = .* is not allowed: "
        "expected a finite number",
    ) as info:
        config.with_overrides(
            [f"{section}.{key}={value}"]
            if not key.startswith(("C_", "tau"))
            else [f"{section}.{key}=[{value}, 0.0]"]
        )
    assert "> 0" not in str(info.value)


@pytest.mark.parametrize(
    ("item", "pattern"),
    [
        (
            "problem.N=1001",
            r"problem\.N = 1001 is not allowed: at most 1000 \(ALD needs ~1000 "
            r"B·N² of memory per trajectory, 957 MiB here",
        ),
        ("problem.N=100000", r"at most 1000 .*9\.31e\+03 GiB"),
        ("problem.N=9223372036854775807", r"at most 1000 .*GiB here"),
        (
            "dataset.n_trajectories=1000000000000",
            r"dataset\.n_trajectories = 1000000000000 must "
            r"lie in \[1, 1000000\] \(the data set is assembled",
        ),
        ("problem.substeps=1001", r"problem\.substeps = 1001 must lie in \[1, 1000\]"),
        ("evaluate.table2_N=[10, 5000]", r"evaluate\.table2_N = \[10, 5000\] .*\[2, 1000\]"),
        (
            "train.seed=-1",
            r"train\.seed = -1 is not allowed: seeds are integers in \[0, 2\*\*63 - 1\]",
        ),
        ("evaluate.seed=9223372036854775808", r"evaluate\.seed = 9223372036854775808 .*64 bits"),
        (
            "solver.max_inner=" + "9" * 4000,
            r"solver\.max_inner = 99999999999999999999… \(4000 digits\) "
            r"is not allowed: integers here fit in 64 bits",
        ),
        ("problem.N=" + "9" * 5000, r"--set problem\.N: an integer has more than 4300 digits"),
        ("problem.integrator=" + "x" * 5000, r"problem\.integrator = 'x{58}… is not allowed"),
    ],
)
def test_upper_bounds_and_digits_have_reasons(config, item, pattern):
    with pytest.raises(ConfigError, match=pattern) as info:
        config.with_overrides([item])
    assert len(str(info.value)) < 300  # a huge value is shortened, never echoed whole


def test_config_file_with_a_huge_integer_or_binary_junk(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text(f"[problem]\nN = {'9' * 5000}\n")
    with pytest.raises(ConfigError, match=r"--config .*c\.toml: an integer has more than"):
        load_config(path)
    path.write_bytes(b"\xff\xfe junk")
    with pytest.raises(ConfigError, match=r"--config .*c\.toml: not a text \(UTF-8\) file"):
        load_config(path)


@pytest.mark.parametrize(("section", "key"), _float_fields())
def test_every_float_field_rejects_nan(config, section, key):
    pattern = rf"{section}\.{key} = nan"
    with pytest.raises(ConfigError, match=pattern):
        Config.from_dict({section: {key: float("nan")}})
    # also when the section is built directly (no parsing on the way)
    if section == "workspace":
        ws = config.workspace
        name, bound = key.rsplit("_", 1)
        i = ws.names.index(name)
        attr = "lower" if bound == "min" else "upper"
        values = list(getattr(ws, attr))
        values[i] = float("nan")
        bad = dataclasses.replace(ws, **{attr: tuple(values)})
    else:
        bad = dataclasses.replace(getattr(config, section), **{key: float("nan")})
    with pytest.raises(ConfigError, match=pattern):
        config.replace(**{section: bad})


def test_bad_values_in_dict_raise(config):
    with pytest.raises(ConfigError, match=r"unknown configuration section 'nope'"):
        Config.from_dict({"nope": {}})
    with pytest.raises(ConfigError, match=r"unknown key machine\.zzz"):
        Config.from_dict({"machine": {"zzz": 1.0}})
    with pytest.raises(ConfigError, match=r"section 'machine' must be a table"):
        Config.from_dict({"machine": 3})
    with pytest.raises(ConfigError, match=r"workspace\.x_max = 0\.1 .*workspace\.x_min = 0\.5"):
        Config.from_dict({"workspace": {"x_min": 0.5, "x_max": 0.1}})


def test_invalid_sections_rejected_on_construction():
    with pytest.raises(ConfigError, match=r"machine\.m_ee = -1\.0"):
        Config(machine=MachineConfig(m_ee=-1.0))
    with pytest.raises(ConfigError, match=r"not reachable by machine\.kind = biglide"):
        Config(machine=MachineConfig(L=1.0))
    # a workspace that the short legs can reach is fine
    Config(
        machine=MachineConfig(L=1.0), workspace=WorkspaceConfig.box(x=(-0.3, 0.3), y=(-1.72, -0.72))
    )


# --- load_config --------------------------------------------------------------------------------


def test_load_config_file_then_overrides(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text('[machine]\nm_ee = 250.0\n\n[limits]\nT_max = 7\n[train]\ninputs = "state"\n')
    cfg = load_config(path, ["limits.T_max=9"])
    assert cfg.machine.m_ee == 250.0
    assert cfg.limits.T_max == 9.0
    assert load_config(str(path)).limits.T_max == 7.0
    assert load_config() == Config()


def test_load_config_missing_file(tmp_path):
    path = tmp_path / "missing.toml"
    with pytest.raises(ConfigError, match=r"missing\.toml: cannot read"):
        load_config(path)


def test_load_config_directory(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path)


def test_load_config_invalid_toml(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("[machine\nm_ee = ")
    with pytest.raises(ConfigError, match=r"bad\.toml: not valid TOML") as info:
        load_config(path)
    assert isinstance(info.value.__cause__, tomllib.TOMLDecodeError)


def test_load_config_bad_value_in_file(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text("[limits]\nh_min = 0.5\nh_max = 0.1\n")
    with pytest.raises(ConfigError, match=r"limits\.h_max = 0\.1 .*limits\.h_min = 0\.5"):
        load_config(path)


# --- hash ---------------------------------------------------------------------------------------


def test_hash_is_stable_and_changes_with_a_value(config):
    h = config.hash()
    assert h == Config().hash()
    assert len(h) == 16
    int(h, 16)
    assert config.with_overrides(["machine.m_ee=200.0"]).hash() == h
    assert config.with_overrides(["machine.m_ee=200.5"]).hash() != h
    assert config.with_overrides(["dataset.seed=2025"]).hash() != h
    assert config.with_overrides(["train.inputs=state+goal"]).hash() != h


def test_hash_is_the_same_in_another_process(config):
    import subprocess
    import sys

    out = subprocess.run(
        [sys.executable, "-c", "from pkmpipe.config import Config; print(Config().hash())"],
        capture_output=True,
        text=True,
        check=True,
    )
    assert out.stdout.strip() == config.hash()


# --- machine kinds ------------------------------------------------------------------------------


def test_default_kind_is_the_papers_machine(config):
    assert config.machine.kind == "biglide"
    assert config.to_dict()["machine"]["kind"] == "biglide"
    assert kind_config("biglide") == config


def test_a_kind_alone_gives_its_complete_defaults():
    cfg = Config().with_overrides(["machine.kind=stewart"])
    assert cfg == kind_config("stewart") == load_config(overrides=["machine.kind=stewart"])
    assert cfg.machine.kind == "stewart"
    assert cfg.workspace.names == ("x", "y", "z", "phi", "theta", "psi")
    assert cfg.workspace.z_min == pytest.approx(1.9)
    assert len(cfg.limits.tau_max) == cfg.machine.n_act == 6
    # the defaults differ from the paper's where the kind sets them
    assert cfg.limits.tau_max != Config().limits.tau_max
    assert cfg.limits.velocity_limits(cfg.machine) == (0.2,) * 6
    assert cfg.limits.acceleration_limits(cfg.machine) == (10.0,) * 3 + (25.0,) * 3


def test_explicit_values_are_kept_across_a_change_of_kind(tmp_path):
    cfg = Config().with_overrides(["limits.T_max=8", "cost.w_t=0.5"])
    moved = cfg.with_overrides(["machine.kind=stewart"])
    assert (moved.limits.T_max, moved.cost.w_t) == (8.0, 0.5)
    assert moved.workspace == kind_config("stewart").workspace
    # a file's values count as set, even where they equal a default
    path = tmp_path / "c.toml"
    path.write_text("[limits]\nT_max = 10.0\nh_max = 0.5\n")
    loaded = load_config(path, ["machine.kind=stewart"])
    assert (loaded.limits.T_max, loaded.limits.h_max) == (10.0, 0.5)
    assert load_config(overrides=["machine.kind=stewart", "limits.T_max=7"]).limits.T_max == 7.0
    back = moved.with_overrides(["machine.kind=biglide"])
    assert back == Config().with_overrides(["limits.T_max=8", "cost.w_t=0.5"])


@pytest.mark.parametrize("kind", ["biglide", "stewart"])
def test_toml_round_trip_of_every_kind(kind):
    cfg = kind_config(kind)
    text = cfg.to_toml()
    assert Config.from_dict(tomllib.loads(text)) == cfg
    assert tomllib.loads(text)["machine"]["kind"] == kind


KIND_ERRORS = [
    (
        ["machine.kind=delta"],
        r"machine\.kind = 'delta' is not allowed; allowed: biglide, .*stewart",
    ),
    (["machine.kind=3"], r"machine\.kind = 3 is not allowed; allowed: biglide"),
    (
        ["machine.kind=stewart", "machine.r=0.5"],
        r"unknown key machine\.r for machine\.kind = stewart; allowed: .*r_b",
    ),
    (
        ["machine.kind=stewart", "workspace.z_max=4.0"],
        r"workspace box \(.*z in \[1\.9, 4\.0\].*not reachable by machine\.kind = stewart",
    ),
    (
        ["machine.kind=stewart", "limits.tau_max=[1.0, 2.0]"],
        r"limits\.tau_max = \[1\.0, 2\.0\] is not allowed: expected 6 values, one per actuator",
    ),
    (["limits.omega_max=1.0"], r"unknown key limits\.omega_max for machine\.kind = biglide"),
    (["workspace.z_min=0.0"], r"unknown key workspace\.z_min for machine\.kind = biglide"),
]


@pytest.mark.parametrize(
    ("overrides", "pattern"), KIND_ERRORS, ids=[" ".join(o) for o, _ in KIND_ERRORS]
)
def test_kind_errors_name_the_field(overrides, pattern):
    with pytest.raises(ConfigError, match=pattern) as info:
        load_config(overrides=overrides)
    assert "\n" not in str(info.value)


def test_sections_that_do_not_fit_the_machine_are_refused():
    with pytest.raises(
        ConfigError, match=r"workspace: the box is over \(x, y\); machine\.kind = stewart"
    ):
        Config(machine=kind_config("stewart").machine)
