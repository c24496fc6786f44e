"""koopenv: a speed-advisory Gymnasium environment with a Koopman-RLS human-driver surrogate.

Pipeline (one subpackage per stage, lower layers never import higher ones)::

    koopenv.vehicle   PHEV longitudinal + powertrain + battery model (2017 Pacifica Hybrid)
    koopenv.route     route description: limits, stops, lights, turns, grade
    koopenv.advisory  eco-driving dynamic program -> advisory speed profile
    koopenv.drivers   driver models: synthetic humans, Koopman EDMD, RLS, IDM
    koopenv.data      the synthetic human-subject study and the log schema
    koopenv.envs      the Gymnasium environments
"""

__version__ = "0.1.0"

from koopenv.jit import configure_cache  # noqa: E402

configure_cache()  # before any compiled function is defined (koopenv.jit)

from koopenv.envs.registration import register_envs  # noqa: E402

register_envs()  # Gymnasium 1.x reads no entry points: `import koopenv` registers the envs
