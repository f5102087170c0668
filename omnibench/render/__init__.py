"""omnibench.render"""
