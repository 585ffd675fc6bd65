"""Presentation: the figure-ready dataset of every analysis kind, its figure and
its section of results/report.md."""
