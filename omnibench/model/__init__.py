"""omnibench.model"""
