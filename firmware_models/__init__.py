"""Control algorithms as firmware models: the code a joint card runs, installed with the package."""
