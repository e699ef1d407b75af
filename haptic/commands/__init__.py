"""The CLI's commands, one module per area; each has ``register(group)``.

Commands parse options, call the library and print; they hold no logic of their own.
"""
