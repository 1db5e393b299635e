"""AND shards: the language-neutral schema, the writer, the reader and the dataset manifest."""
