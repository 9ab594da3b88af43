"""Print the key-expression table (it is pasted into schemas/README.md)."""

from schemas.keys import markdown_table

print(markdown_table())
