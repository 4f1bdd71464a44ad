import wordcount.stages  # noqa: F401 - registers the stages
