error: S: no such file
