"""What training adds to the learned simulator (bench.case): noise, pushforward, objective and
optimiser, the jitted step, validation, the Trainer and its loop."""
