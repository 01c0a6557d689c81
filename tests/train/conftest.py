from tests.models.conftest import dataset, dataset_path  # noqa: F401  (shared fixtures)
