"""Cloud preprocessing (Open3D, imported on use) and viewpoint planning with its ablations.

`preprocess.preprocess(raw, config=...)` cleans a raw camera cloud; `viewpoints.plan_viewpoints`
is the paper's Algorithm 1 over the clean cloud.
"""
