"""The data layer: frames and their sources (BOP datasets, folders, bags, RealSense), object
models, dataset catalog, the synthetic scenes and the replica. Imports only the ground floor."""
