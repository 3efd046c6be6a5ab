"""Thin service adapters over the pgg core: the gateway (public REST API) and the
grounding, perception and augmentation stage services, each a FastAPI app with its
own pydantic-settings class (``PGG_`` prefix), runnable alone with uvicorn."""
