"""Generated gRPC stubs of proto/pgg/v1 (do not edit; run scripts/gen_protos.py)."""
