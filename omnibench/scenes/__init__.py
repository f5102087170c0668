"""omnibench.scenes"""
