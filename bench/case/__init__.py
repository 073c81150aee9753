"""The learned simulator, in one place: what a dataset's metadata says about its geometry
(`geometry`), the model and everything it needs resolved from a training config and a dataset
(`learned_case`), and the one model step, model -> integrate -> shift the window (`step`).

Training (bench.train.trainer), rollouts (bench.rollout), the stability report and the
LagrangeBench importer build on these; a rollout needs no Trainer and reads no training data.
"""
