"""The site's home page is the README (docs/index.md links to it), whose links point into docs/ as
GitHub shows them: from inside docs/ they lose that prefix."""

import re

README_LINK = re.compile(r"\]\(docs/")


def on_page_markdown(markdown: str, page, **_) -> str:
    return README_LINK.sub("](", markdown) if page.file.src_uri == "index.md" else markdown
