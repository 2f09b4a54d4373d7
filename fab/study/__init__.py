"""Design studies: many designs composed with the fabrication pipeline (the layer above design/ and
fab/job/: design/ never imports fab/). ``voxel_length``: the paper's Fig. 4f (fitness and print time
against voxel length); ``grid``: a grid of design jobs on dask.distributed, stored by key (``store``)."""
