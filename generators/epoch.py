"""The training stream: a generator's images pass after pass, as one endless ``PyDataset``.

Keras 3 stops an epoch when a finite dataset runs out, but the original's epoch (``--steps``)
spans several passes over the images. Sample k of the stream is image ``order_p[k mod N]`` of pass
p = k // N, where ``order_p`` is :meth:`Generator.pass_order`, and its augmentation stream comes
from (seed, p, image): every batch is a pure function of its index, so parallel workers and
resumed runs (``start_batch``) see exactly the batches an uninterrupted run would. Batches are
always full (they run on into the next pass), which a distribution strategy needs to give every
replica a share.

Example:
    >>> stream = EpochDataset(generator, start_batch=0, workers=1)  # doctest: +SKIP
    >>> inputs, targets = stream[0]  # doctest: +SKIP
"""
import keras

from generators.common import collate


class EpochDataset(keras.utils.PyDataset):
    """An endless stream of ``generator``'s batches starting at batch ``start_batch``.

    Args:
        generator (generators.common.Generator): the training generator (its batch size, seed,
            shuffling and augmentation).
        start_batch (int): index of the first batch (epoch × steps when resuming).
        workers, use_multiprocessing, max_queue_size: keras ``PyDataset`` loading options.
    """

    def __init__(self, generator, start_batch=0, workers=1, use_multiprocessing=False, max_queue_size=10):
        super().__init__(workers=workers, use_multiprocessing=use_multiprocessing, max_queue_size=max_queue_size)
        self.generator = generator
        self.start_batch = int(start_batch)

    @property
    def num_batches(self):
        return None

    def __len__(self):
        # Only for code that insists on a length; the dataset is endless (num_batches None).
        return len(self.generator)

    def sample_indices(self, index):
        """(pass, image index) of every sample of batch ``index``."""
        size, batch_size = self.generator.size(), self.generator.batch_size
        first = (self.start_batch + int(index)) * batch_size
        samples = []
        for position in range(first, first + batch_size):
            pass_index, offset = divmod(position, size)
            samples.append((pass_index, int(self.generator.pass_order(pass_index)[offset])))
        return samples

    def __getitem__(self, index):
        return collate([
            self.generator.load_sample(image, rng=self.generator.sample_rng(image, epoch=pass_index))
            for pass_index, image in self.sample_indices(index)
        ])  # fmt: skip
