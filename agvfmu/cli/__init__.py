"""The command line: ``common`` (consoles, the one failure path), one module per command
group (``fmu``, ``perf``, ``mavlink``) and ``main``, which assembles them into one app."""
