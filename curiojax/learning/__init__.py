"""Learning traversability: ReliefF (`relief`), the online dual SVM (`learner`) and its stream with the
curiosity band (`stream`), the batch SVMs of both biases (`batch_svm`), feature scaling (`scaling`), the
sweep's cells and results (`grid_config`) and the sweep under one jit (`grid`), test scores (`scores`)."""
