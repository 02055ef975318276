"""Training: the experiment spec, the learning-rate schedule, the data sampler and the loop.

Import from the submodules (``crossview.train.spec``, ``crossview.train.schedule``, ...); this
package file stays empty so that importing the spec never pulls in the training loop.
"""
