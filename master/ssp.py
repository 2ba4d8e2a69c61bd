"""``railquake ssd``: the three units of a scenario as an SSP package, so
that an independent FMI master (libcosim, ...) can run the gravity-only
(mean-value) case without our master.

The package is one ``.ssp`` file (a zip): ``SystemStructure.ssd`` at its root
and the three FMUs under ``resources/``.  One self-contained file is what the
SSP standard exchanges, and libcosim and fmpy open it as it is; with an
``--out`` path that does not end in ``.ssp`` the same content is written as
a folder instead (for reading the SSD or editing it by hand).

What the SSD holds, all generated from the FMUs' modelDescriptions:

* the three components (flat system, no nesting);
* every connection: an output of one unit feeds the input of the same name
  of another, the protocol's rule (fmus.protocol.connected; no per-variable
  table);
* the connectors of each unit (all its inputs and outputs) with their types
  and units, and the unit definitions;
* parameter bindings: the scenario TOML for each unit's ``scenario``, the
  values a master sets at set-up for a gravity run on one lane
  (fmus.protocol.setup_values for an "external" master: ``inputs_at_step_end = 0`` for both
  vehicle and structure: a generic master hands values valid at the start of
  a step; the structure's look-ahead and the vehicle's use of it, as for our
  Jacobi run), and what our master hands over during initialization, which an
  SSP master cannot compute: the vehicle's calculated parameters (axle data,
  suspension Jacobians) as the structure's parameters of the same name, and
  the structure's calculated ``axle[k].x0`` as the excitation's parameters.
  Those values are read from the units themselves (instantiated once with
  fmpy up to initialization mode), so they are bit for bit what the units
  publish;
* the default experiment: start 0, stop at the structure's calculated
  duration, and libcosim's fixed-step algorithm (``osp:`` annotation) with
  the scenario's communication step.

libcosim's SSD parser matches the literal prefixes ``ssd:``, ``ssc:``,
``ssv:`` and ``osp:``, so the document is written as text with exactly those
prefixes, not through a namespace-aware serializer.
"""
from __future__ import annotations

import io
import shutil
import tempfile
import zipfile
from pathlib import Path
from xml.sax.saxutils import escape

from fmpy import read_model_description

from railquake.fmus import protocol

from . import user_vehicle
from .cosim import enter_initialization
from .fmu_unit import FmuUnit
from .scenario import Scenario, load

from .outpath import file_out

SSD_NAME = "SystemStructure.ssd"
COMPONENTS = ("excitation", "structure", "vehicle")  # component name = unit kind
_NS = {"ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
       "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
       "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
       "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations"}
_BASE_UNITS = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")


# ---------------------------------------------------------------------- model
class Unit:
    """One FMU as the SSD sees it: its path and modelDescription."""

    def __init__(self, kind: str, path: Path):
        self.kind, self.path = kind, Path(path)
        self.md = read_model_description(str(path))
        self.vars = {v.name: v for v in self.md.modelVariables}

    def names(self, causality: str) -> list:
        return [v.name for v in self.md.modelVariables if v.causality == causality]

    @property
    def source(self) -> str:
        return f"resources/{self.path.name}"


def connections(units: dict) -> list:
    """(start unit, variable, end unit) for every output of one unit that has
    the name of an input of another (fmus.protocol.connected; an input with
    two sources, or of another type than its source, is an error)."""
    out = []
    for dst in units.values():
        inputs = dst.names("input")
        sources = {}  # input name -> the units whose output feeds it
        for src in units.values():
            if src is not dst:
                for name in protocol.connected(src.names("output"), inputs):
                    sources.setdefault(name, []).append(src)
        for name in (n for n in inputs if n in sources):
            src = sources[name]
            if len(src) > 1:
                raise ValueError(f"input {dst.kind}.{name} has several sources: "
                                 + ", ".join(u.kind for u in src))
            if src[0].vars[name].type != dst.vars[name].type:
                raise ValueError(f"{src[0].kind}.{name} ({src[0].vars[name].type}) cannot "
                                 f"feed {dst.kind}.{name} ({dst.vars[name].type})")
            out.append((src[0].kind, name, dst.kind))
    return out


def _scenario(scenario):
    """A master.scenario.Scenario from itself or a scenario file path (its
    user's vehicle FMU, if any, found and checked: master.user_vehicle)."""
    return scenario if isinstance(scenario, Scenario) else user_vehicle.attached(load(scenario))


def setup_values(sc) -> dict:
    """Parameters a generic (Jacobi) master sets for a gravity run on one
    lane, per unit (fmus.protocol.gravity_run_values)."""
    return protocol.gravity_run_values(sc.params, sc.text, "external")


def handover_values(units: dict, values: dict) -> tuple:
    """What our master hands over in initialization mode, read from the units:
    (vehicle -> structure parameters, structure -> excitation parameters,
    the structure's duration).  The three units are instantiated with fmpy,
    given their set-up values and taken through the first step of our
    master's initialization sequence (master.cosim.enter_initialization)."""
    u = {}
    try:
        for kind in COMPONENTS:
            u[kind] = FmuUnit(units[kind].path, f"ssp-{kind}")
            u[kind].set_values(values[kind])
        veh, st = enter_initialization(u)
        return veh, st, float(u["structure"].get_real(["duration"])[0])
    finally:
        for unit in u.values():
            unit.close()


# ---------------------------------------------------------------------- XML
def _q(value) -> str:
    """An XML attribute value (newlines kept as character references)."""
    return escape(str(value), {'"': "&quot;", "\n": "&#10;", "\r": "&#13;",
                               "\t": "&#9;"})


def _type_element(var) -> str:
    kind = {"Real": "Real", "Integer": "Integer", "Boolean": "Boolean",
            "String": "String"}[var.type]
    unit = f' unit="{_q(var.unit)}"' if var.type == "Real" and var.unit else ""
    return f"<ssc:{kind}{unit}/>"


def _value_element(var, value) -> str:
    if var.type == "Real":
        return f'<ssv:Real value="{float(value)!r}"/>'
    if var.type == "Integer":
        return f'<ssv:Integer value="{int(value)}"/>'
    if var.type == "Boolean":
        return f'<ssv:Boolean value="{"true" if value else "false"}"/>'
    return f'<ssv:String value="{_q(value)}"/>'


def _component(unit: Unit, params: dict) -> list:
    lines = [f'      <ssd:Component name="{unit.kind}" '
             f'type="application/x-fmu-sharedlibrary" source="{_q(unit.source)}">',
             "        <ssd:Connectors>"]
    for v in unit.md.modelVariables:
        if v.causality in ("input", "output"):
            lines.append(f'          <ssd:Connector name="{_q(v.name)}" kind="{v.causality}">'
                         f"{_type_element(v)}</ssd:Connector>")
    lines += ["        </ssd:Connectors>",
              "        <ssd:ParameterBindings>",
              "          <ssd:ParameterBinding>",
              "            <ssd:ParameterValues>",
              f'              <ssv:ParameterSet version="1.0" name="{unit.kind}">',
              "                <ssv:Parameters>"]
    for name, value in params.items():
        var = unit.vars[name]
        if var.causality != "parameter":
            raise ValueError(f"{unit.kind}.{name} is not a parameter ({var.causality})")
        lines.append(f'                  <ssv:Parameter name="{_q(name)}">'
                     f"{_value_element(var, value)}</ssv:Parameter>")
    lines += ["                </ssv:Parameters>",
              "              </ssv:ParameterSet>",
              "            </ssd:ParameterValues>",
              "          </ssd:ParameterBinding>",
              "        </ssd:ParameterBindings>",
              "      </ssd:Component>"]
    return lines


def _units_block(units: dict) -> list:
    defs = {}
    for unit in units.values():
        for u in unit.md.unitDefinitions:
            b = u.baseUnit
            attrs = tuple((k, getattr(b, k)) for k in _BASE_UNITS if getattr(b, k))
            attrs += tuple((k, getattr(b, k)) for k, neutral in (("factor", 1.0),
                                                                 ("offset", 0.0))
                           if b is not None and getattr(b, k) != neutral)
            if defs.setdefault(u.name, attrs) != attrs:
                raise ValueError(f"unit {u.name} is defined differently by the FMUs")
    if not defs:
        return []
    lines = ["  <ssd:Units>"]
    for name, attrs in sorted(defs.items()):
        a = "".join(f' {k}="{v!r}"' if isinstance(v, float) else f' {k}="{v}"'
                    for k, v in attrs)
        lines.append(f'    <ssc:Unit name="{_q(name)}"><ssc:BaseUnit{a}/></ssc:Unit>')
    lines.append("  </ssd:Units>")
    return lines


def system_structure(name: str, units: dict, params: dict, conns: list,
                     stop: float, step: float) -> str:
    """The SSD text."""
    ns = " ".join(f'xmlns:{k}="{v}"' for k, v in _NS.items())
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             "<!-- written by railquake (master/ssp.py): gravity-only run of the three "
             "units; connections and parameters generated from the modelDescriptions -->",
             f'<ssd:SystemStructureDescription {ns} name="{_q(name)}" version="1.0" '
             'generationTool="railquake">',
             f'  <ssd:System name="{_q(name)}">',
             "    <ssd:Elements>"]
    for kind in COMPONENTS:
        lines += _component(units[kind], params[kind])
    lines += ["    </ssd:Elements>", "    <ssd:Connections>"]
    for src, var, dst in conns:
        lines.append(f'      <ssd:Connection startElement="{src}" startConnector="{_q(var)}" '
                     f'endElement="{dst}" endConnector="{_q(var)}"/>')
    lines += ["    </ssd:Connections>", "  </ssd:System>"]
    lines += _units_block(units)
    lines += [f'  <ssd:DefaultExperiment startTime="0.0" stopTime="{float(stop)!r}">',
              "    <ssd:Annotations>",
              '      <ssc:Annotation type="com.opensimulationplatform">',
              "        <osp:Algorithm>",
              f'          <osp:FixedStepAlgorithm baseStepSize="{float(step)!r}"/>',
              "        </osp:Algorithm>",
              "      </ssc:Annotation>",
              "    </ssd:Annotations>",
              "  </ssd:DefaultExperiment>",
              "</ssd:SystemStructureDescription>", ""]
    return "\n".join(lines)


# ---------------------------------------------------------------------- API
def write_ssp(scenario, out_path) -> Path:
    """Build the scenario's three one-lane FMUs and write the SSP package
    (``.ssp`` zip, or a folder if ``out_path`` does not end in ``.ssp``).
    ``scenario``: a master.scenario.Scenario or the path of a scenario file."""
    return _write(_scenario(scenario), Path(out_path))[0]


def _write(sc, out: Path):
    """write_ssp, also returning a summary {connections, parameters, stop, step}."""
    p = sc.params
    # the same units (and cache keys) as build-fmus and run; a user's vehicle FMU
    # in place of the built-in unit (master.user_vehicle)
    paths = user_vehicle.unit_paths(p, 1)
    units = {kind: Unit(kind, paths[kind]) for kind in COMPONENTS}
    # a user's vehicle without the ground input declares none of its parameters
    params = {k: protocol.for_unit(v, units[k].vars) for k, v in setup_values(sc).items()}
    veh, st, duration = handover_values(units, params)
    params["structure"].update(veh)
    params["excitation"].update(st)
    conns = connections(units)
    ssd = system_structure(f"railquake-{sc.name}", units, params, conns, duration,
                           p["cosim"]["step"])

    out.parent.mkdir(parents=True, exist_ok=True)
    if out.suffix == ".ssp":
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w") as z:
            z.writestr(SSD_NAME, ssd, compress_type=zipfile.ZIP_DEFLATED)
            for u in units.values():  # FMUs are zips already: stored
                z.write(u.path, u.source, compress_type=zipfile.ZIP_STORED)
        tmp = out.with_name(out.name + ".tmp")
        tmp.write_bytes(buf.getvalue())
        tmp.replace(out)
    else:
        tmp = Path(tempfile.mkdtemp(prefix=out.name + ".", dir=out.parent))
        try:
            (tmp / "resources").mkdir()
            for u in units.values():
                shutil.copyfile(u.path, tmp / u.source)
            (tmp / SSD_NAME).write_text(ssd)
            if out.exists():
                shutil.rmtree(out)
            tmp.replace(out)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
    info = {"connections": len(conns), "stop": duration, "step": p["cosim"]["step"],
            "parameters": {k: len(v) for k, v in params.items()}}
    return out, info


def not_ssp(path: Path) -> str | None:
    """None for a zip archive with a SystemStructure.ssd (what ``ssd``
    writes, and so may replace), else what the file is."""
    try:
        with zipfile.ZipFile(path) as z:
            ours = "SystemStructure.ssd" in z.namelist()
    except (OSError, zipfile.BadZipFile):
        return "not a zip archive, so not an SSP archive"
    return None if ours else "a zip archive without a SystemStructure.ssd"


def ssd_command(args) -> int:
    sc = _scenario(args.scenario)
    out = file_out(args.out, f"build/ssp/{sc.name}.ssp",  # master.outpath
                   replaces=("an SSP archive", not_ssp))
    path, info = _write(sc, out)
    n_par = ", ".join(f"{k} {n}" for k, n in info["parameters"].items())
    print(f"{path}: {sc.name}, gravity-only run 0-{info['stop']:g} s, step {info['step']:g} s; "
          f"{info['connections']} connections; parameters: {n_par}")
    return 0
