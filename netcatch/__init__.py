"""netcatch: drone-vs-drone interception with a catching net, from JAX training to the flight computer."""

__version__ = "0.1.0"
