"""Participant factories: how the master turns an SSD component into a unit.

The master asks its factory for every component (``create``) and calls ``close`` once
when the run is over (after every unit was freed). :class:`FMUFactory` makes FMU units:
it resolves the component's source inside the SSP (building a project block on the
fly), reads the model description once per file, and shares one extracted folder
between the instances of one FMU file (extracted on first instantiate, removed by
``close``). :class:`ReplacingFactory` puts given participants (a HIL adapter, a test
double) in place of named components and asks another factory for the rest.

A new participant kind is a class implementing :class:`~.participant.Participant` plus a
factory (or a ``replace`` entry) that returns it; the master needs no change.
"""
from __future__ import annotations

import shutil
from pathlib import Path
from typing import Mapping, Protocol

from ..errors import ConfigError
from .participant import Participant
from .ssp import Component, SspPackage


class ParticipantFactory(Protocol):
    def create(self, name: str, component: Component, pkg: SspPackage) -> tuple[Participant, Path | None]:
        """The unit for ``component`` (dotted ``name``) and its FMU file (or None)."""

    def close(self) -> None:
        """Release what ``create`` allocated (extracted folders, worker processes)."""


def fmu_file(comp: Component, path: str, pkg: SspPackage) -> Path:
    """The component's FMU inside the SSP; project blocks are built when missing."""
    src = pkg.ssd.path
    if not comp.source.lower().endswith(".fmu"):
        raise ConfigError(f"component '{path}' source '{comp.source}' is not an .fmu", source=src,
                          element=path)
    f = pkg.resolve(comp.source)
    if not f.is_relative_to(pkg.root):
        raise ConfigError(f"component '{path}' source '{comp.source}' points outside the SSP",
                          source=src, element=path)
    if f.is_file():
        return f
    from ..fmi.build import build_fmu, registry

    block = Path(comp.source).stem
    reg = registry()
    if Path(comp.source).parent.name == "resources" and block in reg:
        return build_fmu(block)
    raise ConfigError(f"FMU file '{comp.source}' of component '{path}' not found (and '{block}' "
                      f"is not a buildable block; blocks: {', '.join(sorted(reg))})",
                      source=src, element=path)


class FMUFactory:
    """FMU units (FMI 2.0 / 3.0) with one shared extraction per FMU file."""

    def __init__(self):
        self._unzipped: dict[Path, Path] = {}

    def unzip_provider(self, fmu: Path):
        """A callable returning the shared extracted folder of ``fmu`` (extracted on first call)."""

        def get() -> Path:
            d = self._unzipped.get(fmu)
            if d is None:
                from .fmu_unit import extract_fmu

                d = self._unzipped[fmu] = extract_fmu(fmu)
            return d
        return get

    def create(self, name: str, component: Component, pkg: SspPackage):
        from .fmu_unit import make_fmu_participant, read_description

        f = fmu_file(component, name, pkg)
        md = read_description(f)
        return make_fmu_participant(name, f, model_description=md, unzip_dir=self.unzip_provider(f)), f

    def close(self) -> None:
        for d in self._unzipped.values():
            shutil.rmtree(d, ignore_errors=True)
        self._unzipped.clear()


class ReplacingFactory:
    """``replace[name]`` for the named components, ``inner`` for the others."""

    def __init__(self, replace: Mapping[str, Participant], inner: ParticipantFactory):
        self.replace, self.inner = dict(replace), inner

    def create(self, name: str, component: Component, pkg: SspPackage):
        if name in self.replace:
            return self.replace[name], None
        return self.inner.create(name, component, pkg)

    def close(self) -> None:
        self.inner.close()
