"""FlingLab's learning core: parameter space, bandit, EI, CEM, baselines, priors, stop rules, runner.

Imports numpy and scipy (and scikit-learn for the GP baseline) only, never another FlingLab package.
"""
