"""omnibench.eval"""
