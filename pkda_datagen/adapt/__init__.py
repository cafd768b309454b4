"""ContactAdapt Optimizer (paper Method C): RL-Configurator, unified reward, residual env, PPO trainer.

``settings`` is light (pydantic only) so the manifest can import it; ``train``
imports torch and stable-baselines3.
"""
