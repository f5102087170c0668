"""omnibench.data"""
