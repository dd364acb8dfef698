"""Generated gRPC stubs; regenerate with clients/python/generate.py."""
