"""The learned simulator, in one place: its config (`config`), features and normalisation
(`features`), graph (`graph`), external-force treatment (`external_force`), the model and
everything it needs resolved for a dataset (`learned_case`), the one model step (`step`), the
rollout with or without relaxation (`simulator`), and its checkpoints (`checkpoint`).

Training (bench.train), evaluation, the stability report and the LagrangeBench importer build on
these; nothing here imports training, and a rollout needs no Trainer and reads no training data.
"""
