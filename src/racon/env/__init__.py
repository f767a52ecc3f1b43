"""The paper's two environments (retrieval and control) as one batched environment."""
