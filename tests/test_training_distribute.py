"""training.distribute: which process writes the files, and the default strategy."""
import types

import pytest

from training.distribute import any_worker, is_chief, make_strategy


def _strategy(task_type, task_id, cluster):
    resolver = types.SimpleNamespace(task_type=task_type, task_id=task_id,
                                     cluster_spec=lambda: types.SimpleNamespace(as_dict=lambda: cluster))  # fmt: skip
    return types.SimpleNamespace(cluster_resolver=resolver)


@pytest.mark.parametrize(("task_type", "task_id", "cluster", "chief"), [
    ("worker", 0, {"worker": ["a", "b"]}, True),  # no chief task: worker 0 writes (TensorFlow's convention)
    ("worker", 1, {"worker": ["a", "b"]}, False),
    ("worker", 0, {"chief": ["c"], "worker": ["a"]}, False),
    ("chief", 0, {"chief": ["c"], "worker": ["a"]}, True),
])  # fmt: skip
def test_only_the_chief_writes(task_type, task_id, cluster, chief):
    assert is_chief(_strategy(task_type, task_id, cluster)) is chief


def test_a_single_process_is_its_own_chief_and_decides_alone():
    import keras

    strategy = make_strategy("default")
    assert strategy.num_replicas_in_sync == 1 and is_chief(strategy)
    model = keras.Sequential([keras.Input((1,)), keras.layers.Dense(1)])
    assert any_worker(model, True) is True and any_worker(model, 0) is False


def test_multi_worker_needs_tf_config(monkeypatch):
    monkeypatch.delenv("TF_CONFIG", raising=False)
    with pytest.raises(SystemExit, match="needs TF_CONFIG"):
        make_strategy("multi-worker")
