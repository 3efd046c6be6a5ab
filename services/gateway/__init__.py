"""The public gateway: REST API over :class:`pgg.pipeline.Pipeline`."""
