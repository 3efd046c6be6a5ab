"""pgg: physico-geospatial grounding for mobile robots."""

__version__ = "0.1.0"
