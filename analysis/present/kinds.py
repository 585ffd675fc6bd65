"""The analysis kinds a sweep can ask for: one registry.

Each kind is a figure-ready dataset (`products`), the figure drawn from it
(`figures`) and its section of the report (`sections`).  The sweep schema's two
enums of analysis names must list exactly these (tests/test_layout.py), and the
workflow's `analysis` rule takes its wildcard from here.
"""
from dataclasses import dataclass
from importlib import import_module


@dataclass(frozen=True)
class AnalysisKind:
    """An analysis kind by the names of its three functions in analysis.present.products,
    .figures and .sections, imported when first used: the workflow reads this registry on
    every Snakemake start (and every cluster job), and matplotlib and scipy.optimize,
    which those modules import, cost it about 2 s."""
    name: str
    product_name: str     # (ensemble, swept, **options) -> figure-ready Dataset
    figure_name: str      # (dataset, swept, path, title) -> None, writes the PNG
    section_name: str     # (dataset, swept) -> report lines

    @property
    def product(self):
        return getattr(import_module("analysis.present.products"), self.product_name)

    @property
    def figure(self):
        return getattr(import_module("analysis.present.figures"), self.figure_name)

    @property
    def section(self):
        return getattr(import_module("analysis.present.sections"), self.section_name)


KINDS = {k.name: k for k in (
    AnalysisKind("nu_vs_tap", "product_nu_vs_tap", "nu_against_taps", "nu_vs_tap"),
    AnalysisKind("nu_vs_parameter", "product_nu_vs_parameter", "nu_vs_parameter", "nu_vs_parameter"),
    AnalysisKind("fits", "product_fits", "fits", "fits"),
    AnalysisKind("profiles", "product_profiles", "profiles", "profiles"),
    AnalysisKind("coordination", "product_coordination", "coordination", "coordination"),
    AnalysisKind("voronoi", "product_voronoi", "voronoi", "voronoi"),
    AnalysisKind("portrait", "product_portrait", "portrait", "portrait"),
    AnalysisKind("nu_vs_time", "product_nu_vs_time", "nu_vs_time", "nu_vs_time"),
)}


def _kind(name):
    if name not in KINDS:
        raise ValueError(f"unknown analysis {name!r}; known: {', '.join(KINDS)}")
    return KINDS[name]


def product(kind, ens, swept, **kw):
    """The figure-ready dataset of one analysis kind."""
    return _kind(kind).product(ens, list(swept), **kw)


def draw(kind, ds, swept, path, title):
    """The figure of one analysis kind, drawn from its dataset."""
    _kind(kind).figure(ds, list(swept), path, title)
