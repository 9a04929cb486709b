"""robomimic reads a fresh `wlm generate` file's metadata: its config package imports (six is
installed), and `file_utils.get_env_metadata_from_dataset` / `get_shape_metadata_from_dataset`
read the file where robomimic's file_utils can be imported at all (it imports robomimic.models,
hence torchvision, which has no CPU build on PyPI for this torch: skipped there, saying so)."""

import pytest

from wlm.experiments.generate import GenerateConfig, generate
from wlm.sim.layout import OBS_FIELDS


def test_robomimic_config_imports():
    pytest.importorskip("robomimic", reason="robomimic is not installed")
    import robomimic.config  # noqa: F401 - needs six


def _file_utils():
    pytest.importorskip("robomimic", reason="robomimic is not installed")
    try:
        import robomimic.utils.file_utils as file_utils
    except Exception as exc:  # torchvision missing, or a CUDA build that cannot load
        pytest.skip(f"robomimic.utils.file_utils cannot be imported: it imports torchvision "
                    f"({type(exc).__name__}: {str(exc).splitlines()[0][:120]})")
    return file_utils


def test_file_utils_reads_the_metadata_of_a_fresh_dataset(tmp_path):
    file_utils = _file_utils()
    import robomimic.utils.obs_utils as ObsUtils

    out = tmp_path / "expert.h5"
    generate(GenerateConfig(episodes=2, steps=6, envs_per_shard=2, seed=1), out, workers=1,
             echo=lambda *_: None)
    env = file_utils.get_env_metadata_from_dataset(str(out))
    assert env["env_name"] and isinstance(env["env_kwargs"], dict)
    keys = [f.name for f in OBS_FIELDS]
    ObsUtils.initialize_obs_utils_with_obs_specs({"obs": {"low_dim": keys}})
    shapes = file_utils.get_shape_metadata_from_dataset(str(out), all_obs_keys=keys)
    assert shapes["ac_dim"] == 12
    assert shapes["all_shapes"]["arm_q"] == [6] and shapes["all_shapes"]["leg_q"] == [4]
