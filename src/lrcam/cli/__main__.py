from lrcam.cli import console_main

console_main()
