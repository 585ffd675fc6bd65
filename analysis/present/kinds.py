"""The analysis kinds a sweep can ask for: one registry.

Each kind is a figure-ready dataset (`products`), the figure drawn from it
(`figures`) and its section of the report (`sections`).  The sweep schema's two
enums of analysis names must list exactly these (tests/test_layout.py), and the
workflow's `analysis` rule takes its wildcard from here.
"""
from dataclasses import dataclass
from typing import Callable

from analysis.present import figures, products, sections


@dataclass(frozen=True)
class AnalysisKind:
    name: str
    product: Callable     # (ensemble, swept, **options) -> figure-ready Dataset
    figure: Callable      # (dataset, swept, path, title) -> None, writes the PNG
    section: Callable     # (dataset, swept) -> report lines


KINDS = {k.name: k for k in (
    AnalysisKind("nu_vs_tap", products.product_nu_vs_tap, figures.nu_against_taps, sections.nu_vs_tap),
    AnalysisKind("nu_vs_parameter", products.product_nu_vs_parameter, figures.nu_vs_parameter,
                 sections.nu_vs_parameter),
    AnalysisKind("fits", products.product_fits, figures.fits, sections.fits),
    AnalysisKind("profiles", products.product_profiles, figures.profiles, sections.profiles),
    AnalysisKind("coordination", products.product_coordination, figures.coordination, sections.coordination),
    AnalysisKind("voronoi", products.product_voronoi, figures.voronoi, sections.voronoi),
    AnalysisKind("portrait", products.product_portrait, figures.portrait, sections.portrait),
    AnalysisKind("nu_vs_time", products.product_nu_vs_time, figures.nu_vs_time, sections.nu_vs_time),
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
