"""Bad configuration fails at load with an error naming the file and the key."""
import pytest
import yaml

from offboard.config import ConfigError, default_config_dir
from offboard.control.mpc import ControllerConfig
from offboard.model.params import VehicleParams


def write(tmp_path, name, data):
    p = tmp_path / name
    p.write_text(yaml.safe_dump(data))
    return p


@pytest.fixture
def vehicle_data():
    return yaml.safe_load((default_config_dir() / "vehicle.yaml").read_text())


@pytest.fixture
def controller_data():
    return yaml.safe_load((default_config_dir() / "controller.yaml").read_text())


@pytest.mark.parametrize("mutate,key,words", [
    (lambda d: d.update(mass_kgg=1.0), "mass_kgg", "unknown key"),
    (lambda d: d.update(mass_kg=-1.0), "mass_kg", "> 0"),
    (lambda d: d.update(mass_kg="heavy"), "mass_kg", "must be a number"),
    (lambda d: d.update(u_min=8.0), "u_min", "below u_max"),
    (lambda d: d.update(u_max=3.0), "u_max", "cannot lift"),
    (lambda d: d.pop("arm_length_m"), "arm_length_m", "missing"),
    (lambda d: d.update(inertia_z_kg_m2=float("nan")), "inertia_z_kg_m2", "finite"),
])
def test_vehicle_errors_name_file_and_key(tmp_path, vehicle_data, mutate, key, words):
    mutate(vehicle_data)
    p = write(tmp_path, "veh.yaml", vehicle_data)
    with pytest.raises(ConfigError) as e:
        VehicleParams.load(p)
    assert str(p) in str(e.value) and key in str(e.value) and words in str(e.value)
    assert e.value.key == key


@pytest.mark.parametrize("mutate,key,words", [
    (lambda d: d["weights"].update(q_diagg=[1] * 12), "weights.q_diagg", "unknown key"),
    (lambda d: d["weights"].update(q_diag=[1] * 11), "weights.q_diag", "list of 12"),
    (lambda d: d["weights"].update(r_diag=[0, 1, 1, 1]), "weights.r_diag", "> 0"),
    (lambda d: d.update(horizon=4.5), "horizon", "integer"),
    (lambda d: d["tau"].update(schedule="paper"), "tau.schedule", "one of"),
    (lambda d: d["augmented_lagrangian"].update(kappa=20.0), "augmented_lagrangian.kappa", "<= 10"),
    (lambda d: d["augmented_lagrangian"].update(mu_max="1e6"), "augmented_lagrangian.mu_max", "1.0e+6"),
    (lambda d: d.update(warm_start="hot"), "warm_start", "one of"),
])
def test_controller_errors_name_file_and_key(tmp_path, controller_data, mutate, key, words):
    mutate(controller_data)
    p = write(tmp_path, "ctrl.yaml", controller_data)
    with pytest.raises(ConfigError) as e:
        ControllerConfig.load(p)
    assert str(p) in str(e.value) and key in str(e.value) and words in str(e.value)


def test_not_a_mapping_and_bad_yaml(tmp_path):
    p = tmp_path / "x.yaml"
    p.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="mapping"):
        VehicleParams.load(p)
    p.write_text("mass_kg: [1,\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        VehicleParams.load(p)
    with pytest.raises(ConfigError, match="cannot read"):
        VehicleParams.load(tmp_path / "missing.yaml")


def test_shipped_configs_load():
    v = VehicleParams.load()
    c = ControllerConfig.load()
    assert v.u_min < v.u_hover < v.u_max and c.horizon == 40


def _with_line_after(text: str, anchor: str, new_line: str) -> tuple[str, int]:
    """``text`` with ``new_line`` inserted after the first line starting with ``anchor``; -> (text, 1-based line)."""
    lines = text.splitlines(keepends=True)
    i = next(k for k, ln in enumerate(lines) if ln.startswith(anchor))
    lines.insert(i + 1, new_line)
    return "".join(lines), i + 2


@pytest.mark.parametrize("name,anchor,dup,key", [
    ("controller.yaml", "horizon:", "horizon: 30\n", "horizon"),
    ("vehicle.yaml", "mass_kg:", "mass_kg: 2.0\n", "mass_kg"),
    ("daemon.yaml", "  rate_hz:", "  rate_hz: 50.0\n", "control.rate_hz"),
    ("sim.yaml", "  listen_port:", "  listen_port: 1\n", "link.listen_port"),
])
def test_duplicate_keys_in_config_files_are_errors_with_file_line_and_key(tmp_path, name, anchor, dup, key):
    """PyYAML keeps the last of two equal keys silently; every config file refuses them, as missions do."""
    from offboard.daemon import DaemonConfig
    from sim_bridge.config import SimConfig
    loader = {"controller.yaml": ControllerConfig, "vehicle.yaml": VehicleParams, "daemon.yaml": DaemonConfig,
              "sim.yaml": SimConfig}[name]
    text, line = _with_line_after((default_config_dir() / name).read_text(), anchor, dup)
    p = tmp_path / name
    p.write_text(text)
    with pytest.raises(ConfigError) as e:
        loader.load(p)
    msg = str(e.value)
    assert msg.startswith(f"{p}:{line}: {key}: duplicate key"), msg
    assert e.value.key == key
    assert f"first at line {line - 1}" in msg


# ---------------------------------------------------------------- the declarative schema
def _schema_classes():
    from offboard.control.ilqr import SolverSettings
    from offboard.estimation.config import EstimationConfig, TelemetryNoise
    from sim_bridge import config as sc
    return [EstimationConfig, TelemetryNoise, SolverSettings, sc.LinkConfig, sc.WindConfig, sc.RigidBodyConfig,
            sc.NoiseConfig, sc.PhysicsConfig, sc.HomeConfig, sc.BatteryConfig, sc.GainsConfig, sc.LockstepConfig,
            sc.EstimatorConfig, sc.SigningConfig]


@pytest.mark.parametrize("cls", _schema_classes(), ids=lambda c: c.__name__)
def test_an_empty_section_gives_the_dataclass_defaults(cls):
    """The loader has no defaults of its own: nothing given = the dataclass's defaults."""
    from offboard.config import Section, load_dataclass
    assert load_dataclass(cls, Section({}, "x.yaml")) == cls()


def test_shipped_controller_yaml_restates_the_dataclass_defaults():
    """One home per default: a controller.yaml that leaves a key out gets what the shipped one says
    (the dataclass default), not an older value."""
    import dataclasses
    shipped = ControllerConfig.load()
    d = ControllerConfig()
    for f in dataclasses.fields(shipped):
        if f.name != "source":
            assert getattr(shipped, f.name) == getattr(d, f.name), f.name


def test_controller_required_keys_at_their_defaults_give_the_dataclass_defaults():
    from offboard.config import Section
    d = ControllerConfig()
    data = {"horizon": d.horizon, "sample_time_s": d.sample_time_s, "iterations": d.iterations,
            "weights": {"q_diag": list(d.q_diag), "r_diag": list(d.r_diag), "qf_diag": list(d.qf_diag)}}
    assert ControllerConfig.from_section(Section(data, "x.yaml")) == d
    del data["horizon"]
    with pytest.raises(ConfigError, match="x.yaml: horizon: missing"):
        ControllerConfig.from_section(Section(data, "x.yaml"))


@pytest.mark.parametrize("data,key,words", [
    ({"gcs": {"enabeld": True}}, "link.gcs.enabeld", "unknown key"),
    ({"listen_port": 70000}, "link.listen_port", "<= 65535"),
    ({"listen_port": "14580"}, "link.listen_port", "must be an integer"),
    ({"gcs": {"enabled": "yes"}}, "link.gcs.enabled", "true or false"),
    ({"gcs": []}, "link.gcs", "must be a mapping"),
])
def test_schema_errors_name_file_and_dotted_key(data, key, words):
    from offboard.config import Section, load_dataclass
    from sim_bridge.config import LinkConfig
    with pytest.raises(ConfigError) as e:
        load_dataclass(LinkConfig, Section(data, "sim.yaml", "link"))
    assert e.value.source == "sim.yaml" and e.value.key == key and words in str(e.value), str(e.value)


@pytest.mark.parametrize("path,value,key,words", [
    (("line_search", "eps_factor"), 1.0, "line_search.eps_factor", "must be < 1.0"),
    (("line_search", "eps_min"), 2.0, "line_search.eps_min", "<= 1.0"),            # bound: eps_initial
    (("augmented_lagrangian", "mu_max"), 0.5, "augmented_lagrangian.mu_max", ">= 1.0"),  # bound: mu_initial
    (("tau", "n"), 41, "tau.n", "<= 40"),                                           # bound: horizon
    (("estimation", "actuation_delay", "start_s"), 0.09, "estimation.actuation_delay.start_s", "candidates"),
    (("estimation", "telemetry_std", "position_m"), 0.0, "estimation.telemetry_std.position_m", "> 0"),
    (("regularization", "gamma_factor"), True, "regularization.gamma_factor", "must be a number"),
])
def test_schema_bounds_between_fields_and_types(tmp_path, controller_data, path, value, key, words):
    node = controller_data
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value
    p = write(tmp_path, "ctrl.yaml", controller_data)
    with pytest.raises(ConfigError) as e:
        ControllerConfig.load(p)
    assert e.value.key == key and words in str(e.value) and str(p) in str(e.value), str(e.value)


def test_schema_duplicate_key_in_a_nested_section_names_file_line_and_key(tmp_path):
    text, line = _with_line_after((default_config_dir() / "controller.yaml").read_text(), "    step_s:",
                                  "    step_s: 0.02\n")
    p = tmp_path / "controller.yaml"
    p.write_text(text)
    with pytest.raises(ConfigError) as e:
        ControllerConfig.load(p)
    assert str(e.value).startswith(f"{p}:{line}: estimation.actuation_delay.step_s: duplicate key"), str(e.value)
