"""The candidate sources of the planning pipeline, one module per stage.

Each module holds one small stage object (:class:`~urplanner_core.planning.stages.base.Stage`)
that yields candidates for a request; :func:`~urplanner_core.planning.chain.default_chain`
alone knows their order, and ``PipelineConfig.stages`` switches the optional ones.
"""
