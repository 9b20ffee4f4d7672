"""checkerpose.eval: orchestrates the stages; nothing imports it.

One job a module: :mod:`~checkerpose.eval.config` (every TOML parsed once into a typed record),
:mod:`~checkerpose.eval.sampling` (the random draws), :mod:`~checkerpose.eval.dataset` and
:mod:`~checkerpose.eval.bop` (rendering a dataset), :mod:`~checkerpose.eval.manifest` and
:mod:`~checkerpose.eval.items` (reading a dataset or photographs back), :mod:`~checkerpose.eval.scoring`
(one item: detect → estimate → score), :mod:`~checkerpose.eval.run` (scoring many items, supervised
plugins), :mod:`~checkerpose.eval.results` (columns, CSV/Parquet, ``summarise``),
:mod:`~checkerpose.eval.metrics` and :mod:`~checkerpose.eval.crlb` (errors and the Cramér–Rao bound),
:mod:`~checkerpose.eval.montecarlo`, :mod:`~checkerpose.eval.report` (the HTML report),
:mod:`~checkerpose.eval.regress` (the CI gate), :mod:`~checkerpose.eval.parallel` (workers),
:mod:`~checkerpose.eval.tables` (terminal text) and :mod:`~checkerpose.eval.cli` (the ``checkerpose``
command). The readers (results, report, manifest, items, tables) import no stage.

:func:`checkerpose.eval.photometric_bound` (:mod:`~checkerpose.eval.photometric`: the Cramér–Rao bound of the
pixels themselves) is loaded on first use, so importing a reader still loads no stage.
"""

_PHOTOMETRIC = ("PhotometricBound", "UnmodelledImage", "photometric_bound", "photometric_bound_from_records")


def __getattr__(name: str):
    """The photometric bound's names, imported when first asked for (PEP 562)."""
    if name in _PHOTOMETRIC:
        from checkerpose.eval import photometric

        return getattr(photometric, name)
    raise AttributeError(f"module 'checkerpose.eval' has no attribute {name!r}")
