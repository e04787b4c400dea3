"""The clinic server: an HTTPS API in front of the clinic's record, for enrolled home devices.

api.py is the Starlette app (endpoints, the bearer token's scope, limits, the request log);
serve.py runs it under uvicorn with TLS. What moves between records is db/devices.py's and
db/sync/'s; this package only speaks HTTP. docs/server.md describes it.
"""
