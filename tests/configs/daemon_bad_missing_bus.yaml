controller: {law: affosmc}
