"""omnibench.rigs"""
